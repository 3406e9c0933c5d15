from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wildlift.geometry import axis_angle_to_matrix, pixel_rays
from wildlift.geometry.gravity import cam2enu_rotation
from wildlift.sim.render import (
    ANIMAL_BASE,
    LABEL_GROUND,
    LABEL_SKY,
    VEGETATION_BASE,
    _ground_hits_full,
    ellipsoid_normals,
    ground_hits,
    intersect_ellipsoids,
    segment_blocked,
)
from wildlift.sim.scene import Ellipsoids, Terrain


def _one_ellipsoid(center, axis, angle, semi) -> Ellipsoids:
    axis = np.asarray(axis, float)
    rotation = axis_angle_to_matrix(axis / np.linalg.norm(axis), angle)
    return Ellipsoids(np.asarray([center], float), rotation[None], np.asarray([semi], float),
                      np.zeros(1, dtype=np.int64))


vec = st.tuples(*[st.floats(-1, 1) for _ in range(3)]).filter(lambda v: np.linalg.norm(v) > 0.1)


@settings(max_examples=60, deadline=None)
@given(axis=vec, angle=st.floats(0, np.pi), semi=st.tuples(*[st.floats(0.2, 3.0)] * 3),
       seed=st.integers(0, 2**31))
def test_ray_ellipsoid_hits_lie_on_the_surface_and_misses_never_enter(axis, angle, semi, seed):
    rng = np.random.default_rng(seed)
    shapes = _one_ellipsoid((0.0, 0.0, 0.0), axis, angle, semi)
    origin = rng.normal(size=3)
    origin *= 10.0 / np.linalg.norm(origin)
    targets = rng.uniform(-3, 3, (200, 3))
    dirs = targets - origin
    t = intersect_ellipsoids(origin, dirs, shapes)
    hit = np.isfinite(t[0])
    world = origin + t[0, hit, None] * dirs[hit]
    local = (world - shapes.centers[0]) @ shapes.rotations[0] / shapes.semi_axes[0]
    assert np.allclose(np.linalg.norm(local, axis=1), 1.0, atol=1e-9)
    # The normal is the gradient of the implicit surface: it faces back along the ray
    # (the near hit) and is perpendicular to the surface's tangent directions.
    normals = ellipsoid_normals(world, shapes, np.zeros(len(world), dtype=int))
    assert np.all(np.sum(normals * dirs[hit], axis=1) <= 1e-9)
    gradient = shapes.rotations[0] @ (local / shapes.semi_axes[0]).T
    assert np.allclose(normals, (gradient / np.linalg.norm(gradient, axis=0)).T, atol=1e-9)
    # A missing ray never comes inside: sample it densely.
    samples = origin + np.linspace(0, 2, 400)[:, None, None] * dirs[~hit][None]
    inside = np.linalg.norm((samples - shapes.centers[0]) @ shapes.rotations[0]
                            / shapes.semi_axes[0], axis=-1)
    assert np.all(inside > 1 - 1e-6)


def test_segments_are_blocked_only_by_what_lies_between():
    shapes = _one_ellipsoid((0.0, 0.0, 5.0), (0, 0, 1), 0.0, (1.0, 1.0, 1.0))
    origin = np.zeros(3)
    targets = np.array([[0, 0, 10.0], [0, 0, 3.0], [5, 0, 10.0]])
    assert segment_blocked(origin, targets, shapes).tolist() == [True, False, False]


@pytest.fixture(scope="module")
def terrain() -> Terrain:
    return Terrain.random(np.random.default_rng(3), relief=1.5)


@pytest.mark.parametrize("pitch_deg", [-80.0, -30.0, -3.0])
def test_ground_hits_lie_on_the_terrain_and_both_solvers_agree(terrain, pitch_deg):
    K = np.array([[120.0, 0, 80], [0, 120.0, 45], [0, 0, 1]])
    rays = pixel_rays(K, 160, 90).reshape(-1, 3)
    R = cam2enu_rotation(20.0, pitch_deg, 0.0)
    origin = np.array([3.0, -20.0, 6.0])
    dirs = rays @ R.T
    fast = ground_hits(terrain, origin, dirs, (90, 160))
    full = _ground_hits_full(terrain, origin, dirs)
    assert np.array_equal(np.isfinite(fast), np.isfinite(full))
    hit = np.isfinite(full)
    assert hit.any()
    assert np.allclose(fast[hit], full[hit], rtol=1e-6, atol=1e-6)
    points = origin + full[hit, None] * dirs[hit]
    assert np.allclose(points[:, 2], terrain.height(points[:, 0], points[:, 1]), atol=1e-5)
    # Every point of the ray before the hit is above the ground (first crossing).
    frac = np.linspace(0, 1, 50)[:-1]
    before = origin + (full[hit, None, None] * frac[None, :, None]) * dirs[hit, None, :]
    assert np.all(before[..., 2] >= terrain.height(before[..., 0], before[..., 1]) - 1e-6)


def _surface_residual(points: np.ndarray, shapes: Ellipsoids) -> np.ndarray:
    """Distance of each point (M, 3) from the nearest unit-sphere surface among shapes."""
    local = np.einsum("pji,pmj->pmi", shapes.rotations,
                      points[None] - shapes.centers[:, None]) / shapes.semi_axes[:, None]
    return np.min(np.abs(np.linalg.norm(local, axis=-1) - 1.0), axis=0)


@pytest.mark.parametrize("fixture", ["mixed_frames", "elephant_frames"])
def test_depth_and_labels_are_the_geometry_they_name(fixture, request):
    rendered = request.getfixturevalue(fixture)
    scene = rendered.scene
    for f, frame in rendered.frames.items():
        flight = scene.flight
        rays = pixel_rays(flight.K[f], flight.width, flight.height)
        cam = rays * np.where(np.isfinite(frame.depth), frame.depth, 0)[..., None]
        world = cam @ flight.cam2world[f][:3, :3].T + flight.cam2world[f][:3, 3]
        labels = frame.labels
        assert np.array_equal(labels == LABEL_SKY, ~np.isfinite(frame.depth))
        ground = labels == LABEL_GROUND
        g = world[ground]
        assert np.allclose(g[:, 2], scene.terrain.height(g[:, 0], g[:, 1]), atol=1e-4)
        # Depth is float32: ~1e-7 relative, i.e. ~1e-5 of a 20 cm leg's radius at 50 m.
        for animal, shapes in zip(scene.animals, rendered.posed[f], strict=True):
            mine = labels == ANIMAL_BASE + animal.track_id
            if mine.any():
                assert np.max(_surface_residual(world[mine], shapes)) < 1e-4
        plants = scene.vegetation.shapes
        for index in range(len(scene.vegetation.kind)):
            mine = labels == VEGETATION_BASE + index
            if mine.any():
                own = plants.select(plants.owner == index)
                assert np.max(_surface_residual(world[mine], own)) < 1e-4


def test_visible_pixels_are_a_subset_of_the_amodal_mask(mixed_frames):
    for frame in mixed_frames.frames.values():
        for track_id, ((rows, cols), amodal) in frame.amodal.items():
            visible = frame.labels == ANIMAL_BASE + track_id
            assert not np.any(visible[rows, cols] & ~amodal)
            outside = visible.copy()
            outside[rows, cols] = False
            assert not outside.any()


def test_low_flight_sees_sky_above_the_horizon(elephant_frames):
    frame = elephant_frames.frames[0]
    assert (frame.labels[0] == LABEL_SKY).mean() > 0.5
    assert (frame.labels[-1] == LABEL_SKY).sum() == 0
    assert frame.rgb.dtype == np.uint8 and frame.rgb.shape == (136, 240, 3)
