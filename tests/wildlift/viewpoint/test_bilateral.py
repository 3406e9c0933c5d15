"""Bilateral completeness from face grades and the run's suggestions."""

from __future__ import annotations

from wildlift.viewpoint.bilateral import Bilateral, flank


def _row(frame, grade, q=0.5, occlusion=0.0):
    return {"frame": frame, "grade": grade, "q": q, "occlusion_pct": occlusion}


SUGGESTION = {"face": "right", "reason": "never_seen", "frame": 4, "azimuth_deg": -90.0,
              "elevation_deg": 30.0, "bearing_deg": 200.0, "elevation_world_deg": 30.0}


def test_the_best_grade_then_the_best_q():
    f = flank("left", [_row(1, "B", 0.5), _row(2, "A", 0.61), _row(3, "A", 0.7),
                       _row(4, "C", 0.9)], None)
    assert (f.grade, f.frame, f.good, f.suggestion) == ("A", 3, True, None)


def test_a_flank_never_covered_takes_the_runs_suggestion():
    f = flank("right", [_row(1, "F", 0.1)], SUGGESTION)
    assert not f.good and f.grade == "F"
    assert f.suggestion.startswith("never seen: fly on its right, 30° up")
    assert "200° (SSW) from the animal" in f.suggestion


def test_a_covered_flank_below_b_says_what_held_it_back():
    hidden = flank("left", [_row(7, "C", 0.62, occlusion=40.0)], None)
    assert "another animal hides 40% of it at its best frame 7" in hidden.suggestion
    oblique = flank("left", [_row(7, "C", 0.35, occlusion=0.0)], None)
    assert "seen only obliquely" in oblique.suggestion and "Q 0.35" in oblique.suggestion


def test_a_flank_the_frames_never_show():
    f = flank("right", [_row(3, "F", 0.0)], None)
    assert f.suggestion.startswith("not seen in the frames considered: fly on its right")


def test_a_flank_never_scored():
    f = flank("left", [], None)
    assert f.grade is None and "wildlift viewpoints" in f.suggestion


def test_complete_needs_both_flanks_at_a_or_b():
    left, right = flank("left", [_row(1, "B")], None), flank("right", [_row(1, "C")], None)
    b = Bilateral("v", 3, "zebra", left, right)
    assert not b.complete and b.missing == ("right",)
    assert b.line().startswith("track 3 (zebra): missing right; left B at frame 1, right C")
    both = Bilateral("v", 3, None, left, flank("right", [_row(2, "A")], None))
    assert both.complete and both.missing == ()
    assert both.line() == "track 3: complete; left B at frame 1, right A at frame 2"
