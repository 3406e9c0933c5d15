"""Ground snapping: the box base lands on the estimated ground, moving only along up."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wildlift.annotate.fit import Box
from wildlift.annotate.ground import (
    fit_ground_plane,
    nearby,
    snap_percentile,
    snap_ransac,
    snap_track,
)
from wildlift.errors import InputError
from wildlift.geometry import axis_angle_to_matrix

PROPERTY = settings(max_examples=30, deadline=None)
seeds = st.integers(0, 2**32 - 1)


def tilted_ground(rng: np.random.Generator, n: int, tilt: float, noise: float
                  ) -> tuple[np.ndarray, np.ndarray, float]:
    """Noisy points (n, 3) on a plane tilted by ``tilt`` radians about a random horizontal
    axis, in a 20 x 20 patch; returns them and the plane's unit normal and offset."""
    axis = np.r_[rng.normal(size=2), 0.0]
    normal = axis_angle_to_matrix(axis, tilt) @ np.array([0.0, 0.0, 1.0])
    offset = -rng.uniform(-3, 3)
    xy = rng.uniform(-10, 10, (n, 2))
    z = -(offset + xy @ normal[:2]) / normal[2]
    return np.column_stack([xy, z]) + rng.normal(0, noise, (n, 3)), normal, offset


def standing_box(rng: np.random.Generator, height_above: float) -> Box:
    heading = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), rng.uniform(-np.pi, np.pi))
    dims = np.array([3.0, 1.2, 1.6])
    return Box(np.r_[rng.uniform(-2, 2, 2), height_above], dims, heading)


def moved_along_up_only(box: Box, center: np.ndarray) -> bool:
    shift = center - box.center
    return bool(np.allclose(shift - (shift @ box.up) * box.up, 0, atol=1e-9))


@given(seed=seeds, tilt=st.floats(0, np.radians(15)), height=st.floats(-5, 10))
@PROPERTY
def test_ransac_puts_the_base_on_the_plane_despite_clutter(seed, tilt, height):
    rng = np.random.default_rng(seed)
    ground, normal, offset = tilted_ground(rng, 600, tilt, noise=0.01)
    # Bushes and the animal's body: 40 % of the points, above the ground.
    clutter = ground[:400] + np.outer(rng.uniform(0.2, 2.5, 400), normal)
    box = standing_box(rng, height)
    center = snap_ransac(box, np.vstack([ground, clutter]), seed=seed)
    base = center - 0.5 * box.dims[2] * box.up
    assert abs(normal @ base + offset) < 0.02  # on the plane, within twice the noise
    assert moved_along_up_only(box, center)
    plane_normal, _ = fit_ground_plane(np.vstack([ground, clutter]), box.up, threshold=0.08)
    assert plane_normal @ normal > np.cos(np.radians(1))


def test_ransac_is_repeatable_and_refuses_steep_planes():
    rng = np.random.default_rng(0)
    ground, _, _ = tilted_ground(rng, 300, np.radians(5), noise=0.05)
    box = standing_box(rng, 4.0)
    assert np.array_equal(snap_ransac(box, ground, seed=7), snap_ransac(box, ground, seed=7))
    wall = np.column_stack([np.zeros(50), rng.uniform(-5, 5, (50, 2))])  # a vertical plane
    with pytest.raises(InputError, match="no ground plane within 30"):
        snap_ransac(box, wall)


@given(seed=seeds, q=st.floats(1, 20), height=st.floats(-5, 10))
@PROPERTY
def test_percentile_puts_the_base_at_the_ground_height(seed, q, height):
    rng = np.random.default_rng(seed)
    points = np.column_stack([rng.uniform(-5, 5, (500, 2)), rng.normal(1.5, 0.05, 500)])
    box = standing_box(rng, height)
    center = snap_percentile(box, points, q=q)
    assert np.isclose(center[2] - 0.5 * box.dims[2], np.percentile(points[:, 2], q))
    assert moved_along_up_only(box, center)


def test_track_snapping_stands_the_box_on_the_animals_hooves():
    rng = np.random.default_rng(4)
    # A tilted box (animal on a slope): heights are taken along its own up.
    rotation = axis_angle_to_matrix(np.array([1.0, 0.5, 0.0]), np.radians(12))
    box = Box(np.array([1.0, 2.0, 9.0]), np.array([3.0, 1.2, 1.6]), rotation)
    body_local = rng.uniform(-0.5, 0.5, (2000, 3)) * [3.0, 1.2, 1.0]
    hooves_local = np.column_stack([rng.uniform(-1.2, 1.2, (200, 2)), np.full(200, -1.3)])
    animal_world = (np.vstack([body_local, hooves_local]) @ rotation.T) + [0.0, 0.0, 3.0]
    center = snap_track(box, animal_world, q=2)
    hoof_height = (np.array([0.0, 0.0, 3.0]) + rotation @ [0, 0, -1.3]) @ box.up
    assert np.isclose((center - 0.8 * box.up) @ box.up, hoof_height)
    assert moved_along_up_only(box, center)


def test_nearby_measures_horizontal_distance_from_the_centre():
    box = Box(np.array([0.0, 0.0, 5.0]), np.array([6.0, 8.0, 2.0]), np.eye(3))  # half-diag 5
    points = np.array([[9.9, 0, -100], [0, 10.1, 0], [6, 8, 50], [6, 8.1, 5]])
    assert nearby(points, box).tolist() == [True, False, True, False]
    assert nearby(points, box, radius_factor=3).tolist() == [True, True, True, True]


def test_too_few_points_are_refused():
    box = Box(np.zeros(3), np.ones(3), np.eye(3))
    for snap in (snap_ransac, snap_percentile, snap_track):
        with pytest.raises(InputError, match="at least 3"):
            snap(box, np.zeros((2, 3)))
