"""Exemplar NMS, coverage, diversity and grades: spacing, edge cases, thresholds."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wildlift.errors import InputError
from wildlift.viewpoint.coverage import (
    GradeSettings,
    coverage_vector,
    diversity,
    exemplar_frames,
    frame_grades,
    summarise_track,
    track_grade,
)


@given(scores=st.lists(st.floats(0, 1), min_size=1, max_size=60),
       k=st.integers(0, 8), sep=st.integers(0, 15))
@settings(max_examples=80, deadline=None)
def test_nms_keeps_its_spacing_and_is_greedy(scores, k, sep):
    frames = np.arange(len(scores)) * 2  # non-contiguous frame numbers
    score = np.array(scores)
    picked = exemplar_frames(frames, score, k=k, min_separation=sep)
    assert len(picked) <= k and len(set(picked)) == len(picked)
    for a in picked:
        for b in picked:
            assert a == b or abs(frames[a] - frames[b]) >= sep
    assert [score[i] for i in picked] == sorted((score[i] for i in picked), reverse=True)
    if picked:
        assert score[picked[0]] == score.max()
    if len(picked) < k:  # nothing more could have been taken
        for i in set(range(len(score))) - set(picked):
            assert any(abs(frames[i] - frames[j]) < sep for j in picked)


def test_nms_skips_low_and_missing_scores_and_breaks_ties_early():
    frames = np.array([0, 5, 10, 15])
    assert exemplar_frames(frames, np.array([0.5, 0.5, np.nan, 0.2]), k=4,
                           min_separation=1, least=0.3) == [0, 1]
    assert exemplar_frames(frames, np.array([0.5, 0.5, 0.5, 0.5]), k=2,
                           min_separation=6) == [0, 2]
    with pytest.raises(InputError):
        exemplar_frames(frames, np.zeros(3), k=1, min_separation=0)


def test_diversity_edge_cases():
    assert diversity(np.ones(5)) == pytest.approx(1.0)
    assert diversity(np.array([0.7, 0, 0, 0, 0])) == 0.0
    assert diversity(np.zeros(5)) == 0.0
    assert diversity(np.array([0.5, 0.5, 0, 0, 0])) == pytest.approx(np.log(2) / np.log(5))
    with pytest.raises(InputError):
        diversity(np.array([1.0, -1, 0, 0, 0]))


def test_coverage_is_the_share_of_frames_visible():
    visible = np.array([[1, 0, 1, 0, 1], [1, 0, 0, 0, 1], [0, 0, 0, 0, 1], [1, 0, 0, 0, 1]])
    assert coverage_vector(visible).tolist() == [0.75, 0.0, 0.25, 0.0, 1.0]
    assert coverage_vector(np.zeros((0, 5), bool)).tolist() == [0.0] * 5


def test_track_grades_count_covered_faces():
    assert [track_grade(n) for n in range(6)] == ["F", "F", "F", "C", "B", "A"]
    strict = GradeSettings(track_grades=(5, 5, 4))
    assert track_grade(4, strict) == "C"


def test_frame_grades_follow_quality_and_occlusion():
    q = np.array([[0.7, 0.7, 0.5, 0.35, 0.9]])
    visible = np.array([[True, True, True, True, False]])
    occ = np.array([[5.0, 30.0, 20.0, np.nan, 0.0]])
    assert frame_grades(q, visible, occ).tolist() == [["A", "C", "B", "C", "F"]]
    with pytest.raises(InputError, match="ordered"):
        GradeSettings(frame_q=(0.3, 0.5, 0.6))


def test_summary_flags_never_seen_occluded_and_hard_to_photograph():
    frames = np.array([3, 4, 5, 6])
    q = np.array([[0.8, 0, 0.4, 0.2, 0.5]] * 4)
    q[2, 0] = 0.9
    visible = q > 0
    occ = np.where(visible, 0.0, np.nan)
    occ[:, 2] = [60.0, 70.0, 10.0, 80.0]  # left mostly hidden
    v = np.where(visible, 0.6, 0.0)
    e = v * (1 - np.nan_to_num(occ) / 100)
    s = summarise_track(frames, q, visible, occ, e)
    assert s.never_seen.tolist() == [False, True, False, True, False]
    assert s.covered.tolist() == [True, False, False, False, True]
    assert s.n_covered == 2 and s.grade == "F"
    assert s.consistently_occluded.tolist() == [False, False, True, False, False]
    assert s.best_frame[2] == 5 and s.worst_frame[2] == 6
    assert s.best_frame[1] == -1 and np.isnan(s.mean_e[1])
    assert s.exemplars[0][0] == 5  # the best Q first
    assert s.exemplars[1] == []
    assert s.hard_to_photograph == (float(e[visible].mean()) < 0.5)
    assert s.diversity == pytest.approx(diversity(s.coverage))
