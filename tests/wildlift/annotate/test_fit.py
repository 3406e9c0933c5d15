"""Fitted boxes: PCA axes and dims, and the heading proposal."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from wildlift.annotate.fit import (
    Box,
    apply_heading,
    fit_clusters,
    fit_obb,
    propose_heading,
)
from wildlift.errors import InputError
from wildlift.geometry import OrientedBoxes, axis_angle_to_matrix, is_rotation, quat_to_matrix
from wildlift.geometry.gravity import cam2enu_rotation, up_world

PROPERTY = settings(max_examples=40, deadline=None)

rotations = hnp.arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(
    lambda q: np.linalg.norm(q) > 0.1
).map(quat_to_matrix)
seeds = st.integers(0, 2**32 - 1)


def surface_points(dims: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform points (n, 3) on the surface of a box of ``dims`` centred at the origin."""
    areas = np.array([dims[1] * dims[2], dims[0] * dims[2], dims[0] * dims[1]])
    axis = rng.choice(3, n, p=areas / areas.sum())
    local = rng.uniform(-0.5, 0.5, (n, 3)) * dims
    local[np.arange(n), axis] = rng.choice([-0.5, 0.5], n) * dims[axis]
    return local


def volume_points(dims: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-0.5, 0.5, (n, 3)) * dims


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))))


# --- PCA fit ---------------------------------------------------------------------------------

# Sides at least 1.5 times apart, so PCA's order is the box's (l > w > h) despite sampling.
distinct_dims = st.tuples(st.floats(0.2, 3.0), st.floats(1.5, 2.2), st.floats(1.5, 2.2)).map(
    lambda t: np.array([t[0] * t[1] * t[2], t[0] * t[2], t[0]])
)


@given(rotation=rotations, dims=distinct_dims, center=hnp.arrays(np.float64, 3,
                                                                 elements=st.floats(-10, 10)))
@PROPERTY
def test_pca_recovers_a_boxs_axes_and_dims_exactly_from_its_face_grid(rotation, dims, center):
    # A symmetric sample has a covariance diagonal in the box axes: no sampling error.
    points = OrientedBoxes.from_matrices(center[None], dims[None], rotation[None]).face_grid(12)
    box = fit_obb(points.reshape(-1, 3))
    assert is_rotation(box.rotation)
    assert np.allclose(np.abs(np.sum(box.rotation * rotation, axis=0)), 1.0, atol=1e-9)
    assert np.allclose(box.dims, dims, rtol=1e-9)  # the faces hold far more than 2 %
    assert np.allclose(box.center, center, atol=1e-9)


@pytest.mark.parametrize("sampler", [surface_points, volume_points])
@given(rotation=rotations, dims=distinct_dims, seed=seeds)
@settings(max_examples=25, deadline=None)
def test_pca_recovers_a_boxs_axes_and_dims_from_random_points(sampler, rotation, dims, seed):
    rng = np.random.default_rng(seed)
    center = rng.uniform(-10, 10, 3)
    box = fit_obb(sampler(dims, 20_000, rng) @ rotation.T + center)
    # Sampling alone tilts PCA's axes: 0.7 degrees typically, 2.1 the worst of 500 draws.
    assert (np.abs(np.sum(box.rotation * rotation, axis=0)) > np.cos(np.radians(4))).all()
    # Extents are the 2 % and 98 % quantiles: exact for faces, 4 % short for a volume;
    # a tilted axis widens the others by up to ~3 % of the length.
    shrink = 1.0 if sampler is surface_points else 0.96
    assert np.allclose(box.dims, shrink * dims, rtol=0.02, atol=0.03 * dims[0])
    assert np.allclose(box.center, center, atol=0.03 * dims[0])


def test_trim_ignores_flying_pixels():
    rng = np.random.default_rng(3)
    dims = np.array([3.0, 1.0, 1.5])
    points = np.vstack([surface_points(dims, 2000, rng), [[40.0, 0.0, 0.0], [0.0, -30.0, 9.0]]])
    box = fit_obb(points, np.array([0.0, 0.0, 1.0]))
    assert np.allclose(box.dims, dims, rtol=0.02)
    assert fit_obb(points, np.array([0.0, 0.0, 1.0]), trim=0.0).dims[0] > 40


# A giraffe-like box: height is its largest side, so unconstrained PCA calls it the length;
# a rhino-like box: height between length and width, so PCA would call the width vertical.
@pytest.mark.parametrize("dims", [(2.0, 0.8, 4.5), (3.8, 1.1, 1.6), (3.0, 2.0, 1.0)])
@pytest.mark.parametrize("vertical", ["gravity", "eigenvector"])
@given(pitch=st.floats(-90, 0), roll=st.floats(-5, 5), yaw=st.floats(-180, 180),
       heading=st.floats(-np.pi, np.pi), gauge=rotations)
@settings(max_examples=15, deadline=None)
def test_the_gimbal_constraint_picks_the_vertical_axis(dims, vertical, pitch, roll, yaw,
                                                       heading, gauge):
    dims = np.array(dims)
    box_enu = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), heading)
    # The face grid has no sampling error: what is tested is the choice of axes.
    points_enu = OrientedBoxes.from_matrices(
        np.array([[5.0, 20.0, dims[2] / 2]]), dims[None], box_enu[None]
    ).face_grid(10).reshape(-1, 3)
    # The reconstruction's world: ENU in an unknown gauge, at an unknown scale.
    scale, shift = 0.37, np.array([1.0, -3.0, 2.0])
    points_world = scale * points_enu @ gauge.T + shift
    cam2world = np.eye(4)
    cam2world[:3, :3] = gauge @ cam2enu_rotation(yaw, pitch, roll)
    up = up_world(cam2world, pitch, roll)
    box = fit_obb(points_world, up, vertical=vertical)
    true_axes = gauge @ box_enu
    assert angle_deg(box.rotation[:, 2], true_axes[:, 2]) < 1e-5  # up, not just vertical
    assert abs(box.rotation[:, 0] @ true_axes[:, 0]) > 1 - 1e-9
    assert np.allclose(box.dims, scale * dims, rtol=1e-9)
    if dims[2] > dims[1]:  # the case the constraint exists for
        assert abs(fit_obb(points_world).rotation[:, 2] @ true_axes[:, 2]) < 0.5


def test_gravity_keeps_a_tilted_covariance_upright():
    # A neck raised forwards tilts the covariance: the vertical eigenvector leans back.
    rng = np.random.default_rng(5)
    body = volume_points(np.array([2.0, 0.6, 0.8]), 3000, rng)
    neck = rng.uniform(0, 1, (1500, 1)) * np.array([0.9, 0.0, 1.8]) + [0.9, 0, 0.3]
    points = np.vstack([body, neck + rng.normal(0, 0.08, neck.shape)])
    up = np.array([0.0, 0.0, 1.0])
    assert angle_deg(fit_obb(points, up).up, up) < 1e-9
    assert angle_deg(fit_obb(points, up, vertical="eigenvector").up, up) > 10


@pytest.mark.parametrize("points, match", [
    (np.zeros((3, 3)), "at least 4"),
    (np.zeros((10, 3)), "collinear"),
    (np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 3.0]), "collinear"),
    (np.column_stack([np.random.default_rng(0).uniform(size=(10, 2)), np.zeros(10)]),
     "thickness"),
    (np.full((5, 3), np.nan), "NaN"),
])
def test_degenerate_clusters_are_refused(points, match):
    with pytest.raises(InputError, match=match):
        fit_obb(points)


def test_bad_arguments_are_refused():
    points = np.random.default_rng(0).uniform(size=(20, 3))
    with pytest.raises(InputError, match="trim"):
        fit_obb(points, trim=0.5)
    with pytest.raises(InputError, match="zero-length"):
        fit_obb(points, np.zeros(3))
    with pytest.raises(InputError, match="rotation"):
        Box(np.zeros(3), np.ones(3), -np.eye(3))
    with pytest.raises(InputError, match="dims"):
        Box(np.zeros(3), np.array([1.0, 0.0, 1.0]), np.eye(3))


def test_box_quaternion_round_trips():
    R = axis_angle_to_matrix(np.array([1.0, 2.0, 0.5]), 2.0)
    box = Box(np.zeros(3), np.array([3.0, 1.0, 2.0]), R)
    again = Box.from_quat(box.center, box.dims, box.quat_wxyz)
    assert np.allclose(again.rotation, R)
    assert np.allclose(box.base_center, -R[:, 2])


# --- heading ---------------------------------------------------------------------------------


@given(rotation=rotations, signs=hnp.arrays(np.int64, 7, elements=st.sampled_from([-1, 1])))
@PROPERTY
def test_apply_heading_turns_about_up_and_stays_right_handed(rotation, signs):
    flipped = apply_heading(np.broadcast_to(rotation, (7, 3, 3)), signs)
    assert is_rotation(flipped)
    assert np.allclose(flipped[:, :, 2], rotation[:, 2])
    assert np.allclose(flipped[:, :, 0], signs[:, None] * rotation[:, 0])
    assert np.allclose(apply_heading(flipped, signs), rotation)
    with pytest.raises(InputError):
        apply_heading(rotation, 0)


def _track(rng: np.random.Generator, speed: np.ndarray, gauge: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A walk along a gentle curve at ``speed (F,)`` units per frame, in gauge coordinates:
    centres, PCA-like length axes (jittered, random signs), those signs, the true headings."""
    n = len(speed)
    turn = np.cumsum(rng.uniform(-0.03, 0.03, n))  # radians per frame, a wandering walk
    heading = np.column_stack([np.cos(turn), np.sin(turn), np.zeros(n)])
    xy = np.cumsum(speed[:, None] * heading, axis=0)
    centers = xy + rng.normal(0, 0.01, (n, 3))  # reconstruction jitter
    jitter = rng.normal(0, np.radians(3), n)
    axes = np.column_stack([np.cos(turn + jitter), np.sin(turn + jitter), np.zeros(n)])
    flips = rng.choice([-1, 1], n)
    return (centers @ gauge.T, (flips[:, None] * axes) @ gauge.T, flips, heading @ gauge.T)


@given(seed=seeds, gauge=rotations)
@settings(max_examples=20, deadline=None)
def test_heading_follows_a_moving_track_through_random_pca_flips(seed, gauge):
    rng = np.random.default_rng(seed)
    centers, axes, flips, _ = _track(rng, np.full(150, 0.08), gauge)
    signs, confidence = propose_heading(centers, axes, gauge[:, 2])
    assert np.array_equal(signs, flips)  # sign x flip = +1: every axis points forwards
    assert confidence.min() > 0.9


@given(seed=seeds, gauge=rotations)
@settings(max_examples=20, deadline=None)
def test_a_pause_inherits_the_heading_of_the_walk_around_it(seed, gauge):
    rng = np.random.default_rng(seed)
    speed = np.r_[np.full(60, 0.08), np.zeros(60), np.full(60, 0.08)]
    centers, axes, flips, _ = _track(rng, speed, gauge)
    signs, confidence = propose_heading(centers, axes, np.broadcast_to(gauge[:, 2], (180, 3)))
    assert np.array_equal(signs, flips)
    assert confidence.min() > 0.9


@given(seed=seeds, gauge=rotations)
@settings(max_examples=20, deadline=None)
def test_standing_still_gives_consistent_headings_with_low_confidence(seed, gauge):
    rng = np.random.default_rng(seed)
    centers, axes, flips, _ = _track(rng, np.zeros(100), gauge)
    signs, confidence = propose_heading(centers, axes, gauge[:, 2])
    assert len(set(signs * flips)) == 1  # one heading for all frames, whichever it is
    assert confidence.max() < 0.5
    assert np.median(confidence) < 0.2


def test_min_speed_gates_slow_motion_and_frames_set_the_velocity_scale():
    gauge = np.eye(3)
    rng = np.random.default_rng(1)
    centers, axes, _, _ = _track(rng, np.full(50, 0.08), gauge)
    _, confident = propose_heading(centers, axes, gauge[:, 2])
    _, gated = propose_heading(centers, axes, gauge[:, 2], min_speed=0.1)
    assert confident.min() > 0.9 and gated.max() == 0.0
    # The same positions ten frames apart move ten times slower per frame.
    _, sparse = propose_heading(centers, axes, gauge[:, 2], frames=10 * np.arange(50),
                                min_speed=0.01)
    assert sparse.max() == 0.0


@given(seed=seeds, gauge=rotations)
@settings(max_examples=20, deadline=None)
def test_a_prior_decides_the_heading_where_nothing_moves(seed, gauge):
    rng = np.random.default_rng(seed)
    centers, axes, flips, _ = _track(rng, np.zeros(100), gauge)
    # Weak evidence on a few frames, in the frames' own axes, says where the front is.
    prior = np.zeros(100)
    prior[::10] = 0.3 * flips[::10]
    signs, confidence = propose_heading(centers, axes, gauge[:, 2], prior=prior)
    assert np.array_equal(signs, flips)
    assert np.median(confidence) > 0.5
    # Moving frames still outweigh a prior that disagrees on one frame.
    centers, axes, flips, _ = _track(rng, np.full(100, 0.08), gauge)
    wrong = np.zeros(100)
    wrong[50] = -5.0 * flips[50]
    assert np.array_equal(propose_heading(centers, axes, gauge[:, 2], prior=wrong)[0], flips)


def test_heading_degenerate_tracks():
    signs, confidence = propose_heading(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), [0, 0, 1.0])
    assert signs.tolist() == [1] and confidence.tolist() == [0.0]
    with pytest.raises(InputError, match="increasing"):
        propose_heading(np.zeros((2, 3)), np.eye(3)[:2], [0, 0, 1.0], frames=[3, 3])


def test_frames_where_pca_swapped_length_and_width_do_not_flip_the_rest():
    rng = np.random.default_rng(8)
    gauge = np.eye(3)
    centers, axes, flips, _ = _track(rng, np.full(120, 0.08), gauge)
    swapped = slice(50, 56)  # seen end-on: PCA's length axis is the width
    axes[swapped] = np.cross(gauge[:, 2], axes[swapped])
    signs, confidence = propose_heading(centers, axes, gauge[:, 2])
    kept = np.ones(120, bool)
    kept[swapped] = False
    assert np.array_equal(signs[kept], flips[kept])
    assert confidence[kept].min() > 0.9


def test_fit_clusters_reads_the_ground_around_every_frames_masks():
    from wildlift.io import rle
    from wildlift.io.cut3r import Cut3rLayout
    from wildlift.rt.lift import LiftConfig
    from wildlift.rt.types import Reconstruction

    # The camera looks along +z at flat ground 70 away (up is -z); the first frame's
    # mask covers the whole view, so it has no ground around it; the second's does.
    layout = Cut3rLayout.for_frame(512, 288)  # model pixels are video pixels
    K = np.array([[400.0, 0, 256], [0, 400.0, 144], [0, 0, 1]])
    frames = []
    for frame, box in ((0, (slice(None), slice(None))), (1, (slice(80, 160), slice(160, 320)))):
        depth = np.full((288, 512), 70.0)
        mask = np.zeros((288, 512), bool)
        mask[box] = True
        depth[mask] = 60.0
        recon = Reconstruction(frame, depth, np.full(depth.shape, 10.0), np.eye(4), K, layout)
        frames.append((recon, np.array([0.0, 0.0, -1.0]),
                       [{"frame": frame, "det_id": 0, "track_id": 1,
                         "rle": rle.encode(mask)["counts"]}]))
    fits = fit_clusters(frames, LiftConfig(iqr_factor=1e9), size=(288, 512), boxes=False,
                        ground=True)
    assert [f.ground for f in fits] == [None, pytest.approx(-70.0)]
    assert all(f.ground is None for f in fit_clusters(frames, LiftConfig(iqr_factor=1e9),
                                                      size=(288, 512), boxes=False))
