"""The baselines see exactly our detections and give back an id per detection."""

from __future__ import annotations

import numpy as np
import pytest

from wildlift.errors import InputError
from wildlift.eval.baselines import (
    TRACKERS_2D,
    VideoDetections,
    nearest_neighbour_3d,
    run_2d,
    settings_for,
)
from wildlift.rt.track import TrackerConfig


def _detections(objects, n_frames, *, fps=30.0, shuffle=False, seed=0):
    """``objects``: [(label, frames, box_at(f) -> xyxy, centroid_at(f) -> xyz or None)]."""
    rng = np.random.default_rng(seed)
    rows = []
    for label, frames, box_at, centroid_at in objects:
        for f in frames:
            c = centroid_at(f)
            rows.append((f, label, box_at(f), [np.nan] * 3 if c is None else c))
    rows.sort(key=lambda r: r[0])
    if shuffle:  # the order within a frame must not matter
        rows = sorted(rows, key=lambda r: (r[0], rng.random()))
    det_id = np.zeros(len(rows), dtype=int)
    for i in range(1, len(rows)):
        det_id[i] = det_id[i - 1] + 1 if rows[i][0] == rows[i - 1][0] else 0
    return VideoDetections(
        n_frames=n_frames, fps=fps, frame=np.array([r[0] for r in rows]), det_id=det_id,
        label=np.array([r[1] for r in rows]), score=np.full(len(rows), 0.9),
        xyxy=np.array([r[2] for r in rows], dtype=float),
        centroid=np.array([r[3] for r in rows], dtype=float),
        track_id=np.full(len(rows), -1))


def _walker(x0, y0, dx):
    return (lambda f: [x0 + dx * f, y0, x0 + dx * f + 40, y0 + 30],
            lambda f: [0.1 * (x0 + dx * f), 0.1 * y0, 10.0])


def _ids_by_object(dets, ids):
    """{first box x1 at frame 0 ... }: each object's set of ids, keyed by its label+y."""
    out = {}
    for i in range(len(ids)):
        if ids[i] >= 0:
            out.setdefault((dets.label[i], dets.xyxy[i, 1]), set()).add(int(ids[i]))
    return out


@pytest.mark.parametrize("name", TRACKERS_2D)
@pytest.mark.parametrize("setting", ["default", "matched"])
def test_two_walkers_keep_one_id_each_whatever_the_order(name, setting):
    a, b = _walker(20, 20, 2.0), _walker(20, 200, 2.5)
    dets = _detections([("zebra", range(40), *a), ("zebra", range(40), *b)], 40,
                       shuffle=True)
    kwargs = settings_for(name, setting, fps=30.0)
    if name == "botsort":
        kwargs["enable_cmc"] = False  # no frames here to compensate camera motion with
    ids = run_2d(dets, name, kwargs)
    by_object = _ids_by_object(dets, ids)
    assert len(by_object) == 2
    assert all(len(v) == 1 for v in by_object.values())
    assert by_object[("zebra", 20.0)] != by_object[("zebra", 200.0)]
    # most detections are reported (births may wait for confirmation)
    assert np.mean(ids >= 0) > 0.9


def test_matched_buffer_bridges_a_gap_the_default_one_does_not():
    still = (lambda f: [100, 100, 140, 130], lambda f: [1.0, 1.0, 1.0])
    frames = list(range(10)) + list(range(70, 80))  # 60 frames unseen
    dets = _detections([("rhino", frames, *still)], 80)
    config = TrackerConfig.paper()  # k_miss + k_dormant = 120 frames
    default = run_2d(dets, "bytetrack", settings_for("bytetrack", "default", fps=30.0))
    matched = run_2d(dets, "bytetrack", settings_for("bytetrack", "matched", fps=30.0,
                                                     config=config))
    assert len(set(default[default >= 0].tolist())) == 2
    assert len(set(matched[matched >= 0].tolist())) == 1


def test_settings_are_the_defaults_or_our_policy():
    assert settings_for("ocsort", "default", fps=7.5) == {"frame_rate": 7.5}
    config = TrackerConfig(k_miss=5, k_dormant=7)
    matched = settings_for("ocsort", "matched", fps=7.5, config=config)
    assert matched == {"frame_rate": 30.0, "lost_track_buffer": 12,
                       "minimum_consecutive_frames": 1, "high_conf_det_threshold": 0.0}
    assert settings_for("botsort", "matched", fps=7.5)["track_activation_threshold"] == 0.0
    # What the stitching bridges, where it ran, instead of the tracker's own lifetime.
    assert settings_for("ocsort", "matched", fps=7.5, config=config,
                        lifetime=300)["lost_track_buffer"] == 300
    with pytest.raises(InputError, match="unknown baseline"):
        settings_for("sort", "default", fps=30.0)
    with pytest.raises(InputError, match="must be one of"):
        settings_for("bytetrack", "tuned", fps=30.0)


def test_botsort_with_motion_compensation_needs_the_frames():
    dets = _detections([("zebra", range(3), *_walker(0, 0, 1.0))], 3)
    with pytest.raises(InputError, match="needs the frames"):
        run_2d(dets, "botsort", settings_for("botsort", "default", fps=30.0))
    images = np.zeros((3, 288, 512, 3), dtype=np.uint8)
    ids = run_2d(dets, "botsort", settings_for("botsort", "default", fps=30.0),
                 images=images.__getitem__)
    assert (ids >= 0).any()


def test_nearest_neighbour_follows_walkers_and_respects_class_and_gate():
    a, b = _walker(20, 20, 2.0), _walker(20, 24, 2.0)  # 0.4 units apart, other species
    dets = _detections([("zebra", range(20), *a), ("giraffe", range(20), *b)], 20)
    ids = nearest_neighbour_3d(dets, gate=1.0, lifetime=5)
    by_object = _ids_by_object(dets, ids)
    assert len(by_object) == 2 and all(len(v) == 1 for v in by_object.values())
    # a jump beyond the gate starts a new track
    jump = (lambda f: [0, 0, 10, 10], lambda f: [0.0, 0.0, 0.0] if f < 5 else [3.0, 0.0, 0.0])
    ids = nearest_neighbour_3d(_detections([("zebra", range(10), *jump)], 10), gate=2.0,
                               lifetime=5)
    assert ids.tolist() == [0] * 5 + [1] * 5


def test_nearest_neighbour_lifetime_and_dropped_detections():
    still = (lambda f: [0, 0, 10, 10], lambda f: None if f == 3 else [0.0, 0.0, 0.0])
    frames = [0, 1, 2, 3, 6, 20]
    ids = nearest_neighbour_3d(_detections([("zebra", frames, *still)], 21), gate=1.0,
                               lifetime=4)
    # frame 3 was dropped by the lift; 6 is 4 frames after 2 (alive); 20 is too late
    assert ids.tolist() == [0, 0, 0, -1, 0, 1]
    with pytest.raises(InputError, match="gate must be"):
        nearest_neighbour_3d(_detections([("zebra", [0], *still)], 1), gate=0.0, lifetime=1)


def test_detections_check_their_shapes():
    with pytest.raises(InputError, match="xyxy must have shape"):
        VideoDetections(n_frames=1, fps=30.0, frame=np.zeros(1, int), det_id=np.zeros(1, int),
                        label=np.array(["a"]), score=np.ones(1), xyxy=np.zeros((1, 3)),
                        centroid=np.zeros((1, 3)), track_id=np.zeros(1, int))
    with pytest.raises(InputError, match="must lie in"):
        VideoDetections(n_frames=1, fps=30.0, frame=np.array([4]), det_id=np.zeros(1, int),
                        label=np.array(["a"]), score=np.ones(1), xyxy=np.zeros((1, 4)),
                        centroid=np.zeros((1, 3)), track_id=np.zeros(1, int))
