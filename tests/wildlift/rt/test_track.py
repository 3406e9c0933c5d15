"""The 3D tracker: the Kalman filter against the textbook, then each association rule."""

from __future__ import annotations

import numpy as np
import pytest

from wildlift.errors import InputError
from wildlift.io import rle
from wildlift.rt.track import KalmanCV3D, Observation, Tracker, TrackerConfig, track

PAPER = TrackerConfig.paper()

SHAPE = (120, 200)  # mask (H, W)


def _box(x0: int, y0: int = 40, w: int = 20, h: int = 20) -> np.ndarray:
    mask = np.zeros(SHAPE, bool)
    mask[max(y0, 0):y0 + h, max(x0, 0):x0 + w] = True
    return mask


def _obs(frame: int, centroid, mask=None, det: int = 0, cls: str = "zebra",
         size: float = 1.0, score: float = 1.0) -> Observation:
    return Observation(frame, det, cls, np.asarray(centroid, float),
                       _box(10) if mask is None else mask, size, score)


def _static(tracker: Tracker, frames: range, centroid=(0.0, 0.0, 0.0), mask=None) -> None:
    """One animal standing still over ``frames``."""
    for f in frames:
        tracker.step([_obs(f, centroid, mask)])


def _empty(tracker: Tracker, n: int) -> None:
    for _ in range(n):
        tracker.step([])


def test_the_defaults_are_the_papers_but_three():
    paper = {
        "delta_max": 8.0, "lambda_3d": 0.7, "lambda_2d": 0.3, "iou_threshold": 0.15,
        "soft_gate_distance": 0.3, "k_miss": 20, "k_dormant": 100, "reid_factor": 2.0,
        "position_variance": 0.5, "velocity_variance": 0.1, "measurement_variance": 1.0,
        "dt": 1.0, "initial_position_variance": 1.0, "initial_velocity_variance": 10.0,
        "scale_mode": "absolute", "birth_evidence": 0.0, "tentative_misses": 2,
        "along_ray_weight": 1.0,
    }
    assert TrackerConfig.paper().to_dict() == paper
    changed = {"scale_mode": "normalised", "birth_evidence": 1.0, "along_ray_weight": 0.25,
               "k_miss": 10, "k_dormant": 1}
    assert TrackerConfig().to_dict() == {**paper, **changed}
    with pytest.raises(InputError, match="scale_mode"):
        TrackerConfig(scale_mode="metric")
    with pytest.raises(InputError, match="birth_evidence"):
        TrackerConfig(birth_evidence=-1.0)
    with pytest.raises(InputError, match="tentative_misses"):
        TrackerConfig(tentative_misses=0)


def _herd_with_a_bush(frames: int = 12) -> list[list[Observation]]:
    """An animal seen in every frame (score 0.9) walking right, and a bush far from it
    mistaken for one in frames 3 and 4 (score 0.55)."""
    out = []
    for f in range(frames):
        step = [_obs(f, (0.5 * f, 0.0, 0.0), _box(10 + f), score=0.9)]
        if f in (3, 4):
            step.append(_obs(f, (40.0, 0.0, 0.0), _box(150), det=1, score=0.55))
        out.append(step)
    return out


def test_a_track_that_never_gathers_the_evidence_is_no_identity_and_loses_no_detection():
    config = TrackerConfig.paper(birth_evidence=1.5)
    out = track(_herd_with_a_bush(), config)
    # Every detection comes back, the animal's first ones too (offline: its track
    # confirmed at its second detection, 0.9 + 0.9 x consistency).
    assert len(out) == 14
    animal = [a for a in out if a.det_index == 0]
    assert {a.track_id for a in animal} == {1} and all(a.reason is None for a in animal)
    bush = [a for a in out if a.det_index == 1]
    assert [a.track_id for a in bush] == [None, None]
    assert all("never confirmed: 2 detections" in a.reason and "< 1.5" in a.reason
               for a in bush)
    # The paper's tracker makes the bush an identity.
    paper = track(_herd_with_a_bush(), PAPER)
    assert {a.track_id for a in paper if a.det_index == 1} == {2}
    assert all(a.reason is None for a in paper)


def test_a_tentative_track_ends_after_its_misses_and_is_never_dormant():
    config = TrackerConfig.paper(birth_evidence=5.0, tentative_misses=2)
    tracker = Tracker(config)
    tracker.step([_obs(0, (0.0, 0.0, 0.0), score=0.9)])
    tracker.step([])
    assert tracker.active_ids == (1,) and tracker.dormant_ids == ()
    tracker.step([])
    assert tracker.active_ids == () and tracker.dormant_ids == ()
    assert tracker.never_confirmed() == {1: (1, 0.9)}
    # The same place again is a new track, not a re-identification.
    (a,) = tracker.step([_obs(3, (0.0, 0.0, 0.0), score=0.9)])
    assert a.track_id == 2 and not a.reidentified


def test_evidence_counts_3d_consistency():
    # A new track's prediction is where it was born; a second detection 4.8 units away
    # (of a gate of 8) adds 1 - 4.8 / 8 of its score, one at the prediction all of it.
    config = TrackerConfig.paper(birth_evidence=1.5)
    for x, score, confirmed in ((4.8, 1.0, False), (0.0, 0.6, True), (0.0, 0.4, False)):
        tracker = Tracker(config)
        tracker.step([_obs(0, (0.0, 0.0, 0.0))])
        tracker.step([_obs(1, (x, 0.0, 0.0), score=score)])
        assert (tracker.never_confirmed() == {}) is confirmed, (x, score)
    assert tracker.never_confirmed()[1] == (2, pytest.approx(1.4))


@pytest.mark.parametrize("dt", [1.0, 0.5])
def test_the_kalman_filter_follows_the_textbook_equations(dt):
    rng = np.random.default_rng(2)
    kf = KalmanCV3D(np.array([1.0, -2.0, 3.0]), dt=dt, position_variance=0.5,
                    velocity_variance=0.1, measurement_variance=1.0)
    # The reference, written out: s = [c, c_dot], F, Q, H, R and P0 from the paper.
    I3, Z3 = np.eye(3), np.zeros((3, 3))
    F = np.block([[I3, dt * I3], [Z3, I3]])
    H = np.hstack([I3, Z3])
    Q = np.diag([0.5, 0.5, 0.5, 0.1, 0.1, 0.1])
    R = I3.copy()
    x = np.array([1.0, -2.0, 3.0, 0, 0, 0])
    P = np.diag([1.0, 1.0, 1.0, 10.0, 10.0, 10.0])
    for step in range(60):
        x = F @ x
        P = F @ P @ F.T + Q
        kf.predict()
        np.testing.assert_allclose(kf.x, x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(kf.P, P, rtol=0, atol=1e-9)
        if step % 7 in (3, 4):
            continue  # predictions without a measurement
        z = np.array([0.4, 0.1, -0.2]) * step * dt + rng.normal(0, 0.05, 3)
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        x = x + K @ (z - H @ x)
        P = (np.eye(6) - K @ H) @ P
        kf.update(z)
        np.testing.assert_allclose(kf.x, x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(kf.P, P, rtol=0, atol=1e-9)
    np.testing.assert_allclose(kf.velocity, [0.4, 0.1, -0.2], atol=0.1)
    # Prediction alone carries the position along the velocity, dt per step.
    position, velocity = kf.position.copy(), kf.velocity.copy()
    for _ in range(10):
        kf.predict()
    np.testing.assert_allclose(kf.position, position + 10 * dt * velocity, atol=1e-12)


def test_the_cost_is_the_papers_with_iou_from_bool_or_rle_masks():
    for mask in (_box(20), rle.encode(_box(20))):
        tracker = Tracker(PAPER)
        tracker.step([_obs(0, (0, 0, 0), _box(10))])
        # Same place, box shifted by half its width: IoU = 200 / 600.
        (a,) = tracker.step([_obs(1, (0, 0, 0), mask)])
        assert a.track_id == 1 and a.cost == pytest.approx(0.3 * (1 - 1 / 3))


def test_the_soft_gate_lets_a_close_detection_without_overlap_through():
    tracker = Tracker(PAPER)
    _static(tracker, range(3), mask=_box(10))
    # Disjoint masks (IoU 0) but 2.0 < 0.3 * 8 from the prediction: the same animal.
    (a,) = tracker.step([_obs(3, (2.0, 0, 0), _box(150))])
    assert (a.track_id, a.reidentified) == (1, False)
    assert a.cost == pytest.approx(0.7 * 2.0 / 8 + 0.3, abs=0.01)


def test_without_overlap_a_detection_beyond_the_soft_gate_starts_a_new_track():
    tracker = Tracker(PAPER)
    _static(tracker, range(3), mask=_box(10))
    (a,) = tracker.step([_obs(3, (3.0, 0, 0), _box(150))])
    assert (a.track_id, a.cost) == (2, None)
    # With overlapping masks the same 3 units is an ordinary match ...
    tracker = Tracker(PAPER)
    _static(tracker, range(3), mask=_box(10))
    assert tracker.step([_obs(3, (3.0, 0, 0), _box(14))])[0].track_id == 1
    # ... and beyond delta_max nothing matches, whatever the masks.
    tracker = Tracker(PAPER)
    _static(tracker, range(3), mask=_box(10))
    assert tracker.step([_obs(3, (8.5, 0, 0), _box(10))])[0].track_id == 2


def test_associations_keep_to_one_class():
    tracker = Tracker(PAPER)
    _static(tracker, range(3))
    (a,) = tracker.step([_obs(3, (0, 0, 0), cls="rhino")])
    assert a.track_id == 2 and tracker.active_ids == (1, 2)


@pytest.mark.parametrize(("misses", "dormant"), [(19, False), (20, True)])
def test_a_track_turns_dormant_after_exactly_k_miss_misses(misses, dormant):
    tracker = Tracker(PAPER)
    _static(tracker, range(5))
    _empty(tracker, misses)
    assert tracker.dormant_ids == ((1,) if dormant else ())
    assert tracker.active_ids == (() if dormant else (1,))
    (a,) = tracker.step([_obs(5 + misses, (0.5, 0, 0))])
    assert (a.track_id, a.reidentified) == (1, dormant)
    assert tracker.active_ids == (1,) and tracker.dormant_ids == ()


def _walker_with_a_gap(cls_after: str) -> list[list[Observation]]:
    """Animal A walks +0.2 / frame along x, hidden for frames 30..79; B stands at x = 60."""
    frames = []
    for f in range(100):
        obs = [_obs(f, (60.0, 0, 0), _box(150), det=0)]
        if not 30 <= f < 80:
            obs.append(_obs(f, (0.2 * f, 0, 0), _box(10 + f // 10), det=1,
                            cls="zebra" if f < 30 else cls_after))
        frames.append(obs)
    return frames


def test_a_dormant_track_is_reidentified_after_a_50_frame_gap():
    out = track(_walker_with_a_gap("zebra"), PAPER)
    walker = [a for a in out if a.det_index == 1]
    assert {a.track_id for a in walker} == {2}
    assert [a.frame for a in walker if a.reidentified] == [80]
    back = next(a for a in walker if a.frame == 80)
    assert back.cost is not None and back.cost < 0.7 * 2 + 0.3
    assert {a.track_id for a in out if a.det_index == 0} == {1}


def test_a_dormant_track_is_not_reidentified_across_classes():
    tracker = Tracker(PAPER)
    out = [a for frame in _walker_with_a_gap("rhino") for a in tracker.step(frame)]
    after = {a.track_id for a in out if a.det_index == 1 and a.frame >= 80}
    assert after == {3} and not any(a.reidentified for a in out)
    assert tracker.dormant_ids == (2,)


def test_reidentification_takes_the_nearest_pair_first_and_each_track_once():
    tracker = Tracker(PAPER)
    tracker.step([_obs(0, (0.0, 0, 0), det=0), _obs(0, (10.0, 0, 0), det=1)])
    _empty(tracker, 20)
    assert tracker.dormant_ids == (1, 2)
    # 4.9 is nearest to track 1, so -5.9 is left with track 2, 15.9 away (< 2 * 8), though
    # the cheaper total would pair them the other way round.
    out = tracker.step([_obs(21, (4.9, 0, 0), det=0), _obs(21, (-5.9, 0, 0), det=1)])
    assert [(a.track_id, a.reidentified) for a in out] == [(1, True), (2, True)]


@pytest.mark.parametrize(("gap", "same"), [(119, True), (120, False)])
def test_a_dormant_track_is_removed_after_k_dormant_frames(gap, same):
    # Unmatched for k_miss frames, then for k_dormant more: gone at the end of frame 120.
    tracker = Tracker(PAPER)
    _static(tracker, range(1))
    _empty(tracker, gap)
    assert tracker.dormant_ids == ((1,) if same else ())
    (a,) = tracker.step([_obs(gap + 1, (0.0, 0, 0))])
    assert (a.track_id, a.reidentified) == ((1, True) if same else (2, False))


def test_new_tracks_get_fresh_ids_never_reused():
    cfg = TrackerConfig.paper(k_miss=2, k_dormant=3)
    tracker = Tracker(cfg)
    first = tracker.step([_obs(0, (20.0 * k, 0, 0), det=k) for k in range(3)])
    assert [a.track_id for a in first] == [1, 2, 3]
    second = tracker.step([_obs(1, (20.0 * k, 0, 0), det=k) for k in range(4)])
    assert [a.track_id for a in second] == [1, 2, 3, 4]
    _empty(tracker, 5)
    assert tracker.active_ids == tracker.dormant_ids == ()
    assert tracker.step([_obs(7, (0.0, 0, 0))])[0].track_id == 5


def test_crossing_animals_with_overlapping_masks_keep_their_ids():
    rng = np.random.default_rng(5)
    tracker = Tracker(PAPER)
    ious, ids = [], {}
    for f in range(40):
        # A walks right, B left, 3 units apart in depth; in the image they pass each other.
        a = _obs(f, (-10 + 0.5 * f, 0, 0), _box(20 + 4 * f, 40, 30, 30), det=0)
        b = _obs(f, (10 - 0.5 * f, 0, 3.0), _box(172 - 4 * f, 42, 30, 30), det=1)
        ious.append((a.mask & b.mask).sum() / (a.mask | b.mask).sum())
        both = [a, b] if rng.random() < 0.5 else [b, a]  # the detector's order is arbitrary
        for assignment in tracker.step(both):
            assert ids.setdefault(assignment.det_index, assignment.track_id) == \
                assignment.track_id
    assert sorted(ids.values()) == [1, 2] and max(ious) > 0.8


def test_empty_frames_advance_the_prediction_one_frame_each():
    tracker = Tracker(PAPER)
    for f in range(10):
        tracker.step([_obs(f, (3.0 * f, 0, 0), _box(10 + f))])
    _empty(tracker, 4)  # frames 10..13
    np.testing.assert_allclose(tracker.position(1), [39.0, 0, 0], atol=0.5)
    # At 3 units a frame the animal is at 42 in frame 14; counting only the frames with
    # detections would predict 30, beyond delta_max.
    (a,) = tracker.step([_obs(14, (42.0, 0, 0), _box(24))])
    assert (a.track_id, a.reidentified) == (1, False) and a.cost < 0.3 + 0.1
    with pytest.raises(InputError, match="frame 16 given where frame 15 is due"):
        tracker.step([_obs(16, (48.0, 0, 0))])
    with pytest.raises(InputError, match="one frame's observations"):
        tracker.step([_obs(15, (45.0, 0, 0)), _obs(16, (48.0, 0, 0))])
    with pytest.raises(InputError, match=r"detection 0: the centroid must be a finite \(3,\)"):
        tracker.step([_obs(15, (45.0, 0))])


def _herd(scale: float) -> list[list[Observation]]:
    """Four animals of size ~1 on random walks, each hidden now and then; all lengths x scale."""
    rng = np.random.default_rng(11)
    start = rng.uniform(-15, 15, (4, 3))
    velocity = rng.normal(0, 0.15, (4, 3))
    frames = []
    for f in range(120):
        obs = []
        for k in rng.permutation(4):
            if (f + 30 * k) % 60 < 8:
                continue  # hidden
            centroid = start[k] + velocity[k] * f + rng.normal(0, 0.05, 3)
            u, v = np.clip(np.rint(100 + 5 * centroid[:2]), 0, 180).astype(int)
            obs.append(Observation(f, len(obs), "zebra", scale * centroid, _box(u, v % 100, 12, 12),
                                   scale * rng.uniform(0.8, 1.2)))
        frames.append(obs)
    return frames


def test_the_normalised_mode_does_not_see_the_reconstructions_scale():
    normalised = TrackerConfig.paper(scale_mode="normalised")
    unit = track(_herd(1.0), normalised)
    # Four animals, four identities, none lost during the short hides.
    assert len({a.track_id for a in unit}) == 4
    scaled = track(_herd(37.0), normalised)
    assert [(a.frame, a.det_index, a.track_id, a.reidentified) for a in scaled] == \
        [(a.frame, a.det_index, a.track_id, a.reidentified) for a in unit]
    np.testing.assert_allclose([a.cost or 0.0 for a in scaled], [a.cost or 0.0 for a in unit],
                               rtol=1e-9, atol=1e-12)
    # The paper's absolute delta_max fragments the same herd at 37 times the scale.
    assert len({a.track_id for a in track(_herd(37.0), PAPER)}) > 4


@pytest.mark.parametrize("offset, weight, same", [
    ((0.0, 0.0, 10.0), 1.0, False),  # 10 units along the ray: beyond the gate of 8
    ((0.0, 0.0, 10.0), 0.5, True),  # counted at half: 5
    ((10.0, 0.0, 0.0), 0.5, False),  # across the ray the full distance counts
])
def test_distance_along_the_viewing_ray_counts_at_its_weight(offset, weight, same):
    # The camera looks along +z at the animal from 50 units.
    eye = np.array([0.0, 0.0, -50.0])
    config = TrackerConfig.paper(along_ray_weight=weight, soft_gate_distance=1.0)
    tracker = Tracker(config)
    first = Observation(0, 0, "zebra", np.zeros(3), _box(10), 1.0, eye=eye)
    moved = Observation(1, 0, "zebra", np.asarray(offset), _box(150), 1.0, eye=eye)
    tracker.step([first])
    (a,) = tracker.step([moved])
    assert (a.track_id == 1) is same
    with pytest.raises(InputError, match="along_ray_weight"):
        TrackerConfig(along_ray_weight=0.0)
    # Without the camera centre the weight cannot be honoured: refused, not ignored.
    with pytest.raises(InputError, match="camera centre"):
        Tracker(TrackerConfig.paper(along_ray_weight=0.5)).step([_obs(0, (0.0, 0.0, 0.0))])
