"""The pure parts of `wildlift.interchange.cvat`: the two kabr-tools samples parsed under
both outside rules, the per-frame Hungarian matcher on IoU, and the disagreement report on
synthetic detections made from a sample's boxes (jittered, some missing, one identity
swap), so every number of the report is known."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wildlift.errors import InputError
from wildlift.interchange.cvat import compare, iou_matrix, match_boxes, parse_cvat

KABR = Path(__file__).parents[1] / "data" / "kabr"


def test_the_detector1_sample_has_42_boxes_in_two_tracks():
    parsed = parse_cvat((KABR / "DETECTOR1_DJI_tracks.xml").read_bytes())
    assert parsed.convention == "kabr" and parsed.original_size is None
    assert len(parsed.frames) == 42 and parsed.track_ids == [0, 1]
    assert parsed.labels == ["Grevy", "Grevy"]
    zero = parsed.frames[parsed.box_tracks == 0]
    assert zero.min() == 0 and zero.max() == 30 and not set(range(11, 21)) & set(zero)
    np.testing.assert_allclose(parsed.boxes[0], [2011, 1883, 2133, 1978])


def test_the_miniscene2_sample_s_track_1_starts_at_frame_40():
    parsed = parse_cvat((KABR / "MINISCENE2_DJI_tracks.xml").read_bytes())
    assert parsed.track_ids == [0, 1]
    assert int(parsed.frames[parsed.box_tracks == 1].min()) == 40
    assert [int((parsed.box_tracks == t).sum()) for t in (0, 1)] == [11, 11]


def _with_last_outside(meta: str) -> bytes:
    text = (KABR / "MINISCENE2_DJI_tracks.xml").read_text()
    text = text.replace('<box frame="10" outside="0"', '<box frame="10" outside="1"')
    return text.replace("<annotations>", f"<annotations>{meta}", 1).encode()


def test_an_outside_last_box_is_a_box_for_kabr_and_an_absence_for_cvat():
    kabr_meta = ("<meta><task><size>60</size><original_size><width>5472</width>"
                 "<height>3078</height></original_size><source>x</source></task></meta>")
    kabr = parse_cvat(_with_last_outside(kabr_meta))
    assert kabr.convention == "kabr" and kabr.n_outside == 0 and len(kabr.frames) == 22
    assert kabr.original_size == (5472, 3078)
    cvat_meta = "<meta><task><mode>interpolation</mode><labels/></task></meta>"
    cvat = parse_cvat(_with_last_outside(cvat_meta))
    assert cvat.convention == "cvat" and cvat.n_outside == 1 and len(cvat.frames) == 21
    forced = parse_cvat(_with_last_outside(""), outside="cvat")
    assert forced.n_outside == 1


@pytest.mark.parametrize(("data", "message"), [
    (b"<annotations><track id='0' label='x'><box frame='0'", "not well-formed"),
    (b"<images/>", "not <annotations>"),
    (b"<annotations><track id='a' label='x'/></annotations>", "not an integer"),
    (b"<annotations><track id='0' label='x'><box frame='0' xtl='1' ytl='1' xbr='zz' "
     b"ybr='2'/></track></annotations>", "not a number"),
    (b"<!DOCTYPE a [<!ENTITY b 'c'>]><annotations/>", "document type"),
])
def test_bad_xml_is_one_line(data, message):
    with pytest.raises(InputError, match=message) as error:
        parse_cvat(data, name="f.xml")
    assert "\n" not in str(error.value)


def test_iou_and_the_hungarian_match_per_frame():
    a = np.array([[0, 0, 10, 10], [20, 0, 30, 10]], dtype=float)
    assert iou_matrix(a, a[::-1]).tolist() == [[0.0, 1.0], [1.0, 0.0]]
    assert iou_matrix(a[:1], np.array([[5, 0, 15, 10]]))[0, 0] == pytest.approx(1 / 3)
    # Greedy on their first box would take our first (IoU 0.54) and leave their second
    # 0.05 with our other; the assignment gives each the one it overlaps well.
    theirs = np.array([[0, 0, 10, 10], [5, 0, 15, 10]], dtype=float)
    ours = np.array([[3, 0, 13, 10], [-4, 0, 6, 10]], dtype=float)
    ti, oi, _ = match_boxes(np.zeros(2), theirs, np.zeros(2), ours, min_iou=0.4)
    assert ti.tolist() == [0, 1] and oi.tolist() == [1, 0]
    # The same box among others is its own match.
    theirs = np.array([[1, 0, 11, 10], [3, 0, 13, 10]], dtype=float)
    ours = np.array([[2, 0, 12, 10], [3, 0, 13, 10], [1, 0, 11, 10]], dtype=float)
    ti, oi, iou = match_boxes(np.zeros(2), theirs, np.zeros(3), ours)
    assert ti.tolist() == [0, 1] and oi.tolist() == [2, 1] and iou[0] == 1.0
    ti, _, _ = match_boxes(np.zeros(2), theirs, np.ones(3), ours)  # other frame
    assert len(ti) == 0


def test_the_report_of_jittered_missing_and_swapped_detections():
    """Our detections are DETECTOR1's boxes jittered by up to a pixel, without their
    track 0's boxes at frames 3 and 4, plus one tracked detection of ours they have no box
    for (and an untracked one); our tracks 10 and 11 follow their 0 and 1 until frame 5,
    then swap (their 1 ends at frame 20, their 0 goes on to 30 after a gap)."""
    parsed = parse_cvat((KABR / "DETECTOR1_DJI_tracks.xml").read_bytes())
    rng = np.random.default_rng(0)
    keep = ~((parsed.box_tracks == 0) & np.isin(parsed.frames, [3, 4]))
    frames, boxes = parsed.frames[keep], parsed.boxes[keep] + rng.uniform(-1, 1, (keep.sum(),
                                                                             4))
    det_ids = np.arange(len(frames))
    ours_track = np.where(parsed.box_tracks[keep] == 0, 10, 11)
    swap = frames >= 5
    ours_track[swap] = 21 - ours_track[swap]  # 10 <-> 11
    identities = {(int(f), int(d)): int(t) for f, d, t in zip(frames, det_ids, ours_track,
                                                                strict=True)}
    ti, oi, _ = match_boxes(parsed.frames, parsed.boxes, frames, boxes)
    matched: list[int | None] = [None] * len(parsed.frames)
    for t, o in zip(ti, oi, strict=True):
        matched[t] = int(det_ids[o])
    extra = (5, 999)  # a detection in our track 10 that no box of theirs is
    identities[extra] = 10
    untracked = (6, 998)  # in none of our tracks and none of theirs: they agree
    tracks, switches, merged, unmatched_ours, edits = compare(
        video_id="v", cvat_track_ids=parsed.track_ids, labels=parsed.labels,
        frames=parsed.frames, box_tracks=parsed.box_tracks, matched_det=matched,
        identities=identities,
        detections=[(int(f), int(d)) for f, d in zip(frames, det_ids, strict=True)]
        + [extra, untracked],
        spans={10: (0, 30), 11: (0, 30)}, next_track_id=12)
    zero, one = tracks
    assert (zero.n_boxes, zero.n_matched, zero.unmatched_frames) == (21, 19, [3, 4])
    assert zero.ours == {11: 16, 10: 3} and zero.majority == 11
    assert one.n_matched == 21 and one.ours == {10: 16, 11: 5} and one.majority == 10
    assert [(s.cvat_track_id, s.frame, s.from_track, s.to_track) for s in switches] == [
        (0, 5, 10, 11), (1, 5, 11, 10)]
    assert [(m.track_id, m.parts) for m in merged] == [(10, [(0, 0), (1, 5)]),
                                                        (11, [(1, 0), (0, 5)])]
    assert unmatched_ours == [(5, 999, 10)]
    # Split both at the swap (new ids 12 and 13), then join each first part to the other
    # track's second.
    assert edits == ["wildlift edit split v 10 5", "wildlift edit split v 11 5",
                     "wildlift edit merge v 10 13", "wildlift edit merge v 11 12"]


def test_a_fragmented_track_is_fixed_by_a_merge():
    frames = np.array([0, 1, 2, 3])
    tracks, switches, merged, _, edits = compare(
        video_id="v", cvat_track_ids=[7], labels=["zebra"], frames=frames,
        box_tracks=np.full(4, 7), matched_det=[0, 0, 0, 0],
        identities={(0, 0): 1, (1, 0): 1, (2, 0): 2, (3, 0): 2},
        detections=[(f, 0) for f in range(4)], spans={1: (0, 1), 2: (2, 3)}, next_track_id=3)
    assert [(s.frame, s.from_track, s.to_track) for s in switches] == [(2, 1, 2)]
    assert merged == [] and edits == ["wildlift edit merge v 1 2"]
    assert tracks[0].majority == 1
