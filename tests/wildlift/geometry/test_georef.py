"""Placing reconstruction points east-north-up from the gimbal and the scale, in any
reconstruction gauge."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from wildlift.geometry import quat_to_matrix
from wildlift.geometry.georef import bearing_deg, mean_rotation, offsets_enu
from wildlift.geometry.gravity import cam2enu_rotation

PROPERTY = settings(max_examples=40, deadline=None)

rotations = hnp.arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(
    lambda q: np.linalg.norm(q) > 0.1
).map(quat_to_matrix)
angles = st.tuples(st.floats(-180, 180), st.floats(-89, 0), st.floats(-10, 10))


def _scene(gauge, units_per_metre, shift, ypr, offset_enu):
    """A camera turned by the gimbal ``ypr`` at ENU ``eye`` and a point ``offset_enu``
    metres from it, both carried into a reconstruction world: world = gauge @ enu *
    units_per_metre + shift."""
    eye = np.array([12.0, -7.0, 30.0])
    cam2enu = cam2enu_rotation(*ypr)
    cam2world = np.eye(4)
    cam2world[:3, :3] = gauge @ cam2enu
    cam2world[:3, 3] = gauge @ eye * units_per_metre + shift
    point = gauge @ (eye + offset_enu) * units_per_metre + shift
    return point, cam2world


@given(gauge=rotations, units=st.floats(0.05, 20), ypr=angles,
       offset=hnp.arrays(np.float64, 3, elements=st.floats(-60, 60)),
       shift=hnp.arrays(np.float64, 3, elements=st.floats(-100, 100)))
@PROPERTY
def test_offsets_are_the_true_metres_in_any_gauge(gauge, units, ypr, offset, shift):
    point, cam2world = _scene(gauge, units, shift, ypr, offset)
    for attitude in ("frame", "video"):
        got = offsets_enu(point[None], cam2world[None], np.array([ypr]), 1.0 / units,
                          attitude=attitude)
        np.testing.assert_allclose(got[0], offset, atol=1e-6 * (1 + np.abs(offset).max()))


def test_each_row_has_its_own_scale():
    gauge = quat_to_matrix(np.array([0.9, 0.1, -0.3, 0.2]))
    rows = [_scene(gauge, units, np.zeros(3), (30.0, -45.0, 0.0), np.array([5.0, 8.0, -30.0]))
            for units in (0.5, 2.0)]
    got = offsets_enu(np.array([p for p, _ in rows]), np.array([c for _, c in rows]),
                      np.array([[30.0, -45.0, 0.0]] * 2), np.array([2.0, 0.5]))
    np.testing.assert_allclose(got, [[5.0, 8.0, -30.0]] * 2, atol=1e-9)


def test_one_rotation_for_the_video_averages_a_noisy_gimbal():
    """With the yaw off by +-2 degrees from frame to frame, the video's one rotation is
    nearer the truth than each frame's own."""
    rng = np.random.default_rng(5)
    gauge = quat_to_matrix(np.array([0.7, 0.2, 0.1, -0.4]))
    offset = np.array([20.0, 10.0, -30.0])
    yaws = rng.uniform(-180, 180, 50)
    scenes = [_scene(gauge, 1.0, np.zeros(3), (y, -50.0, 0.0), offset) for y in yaws]
    noisy = np.c_[yaws + rng.normal(0, 2.0, 50), np.full(50, -50.0), np.zeros(50)]
    points, poses = np.array([p for p, _ in scenes]), np.array([c for _, c in scenes])
    frame = offsets_enu(points, poses, noisy, 1.0, attitude="frame")
    video = offsets_enu(points, poses, noisy, 1.0, attitude="video")
    assert np.abs(video - offset).max() < 0.3 < np.abs(frame - offset).max()


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="positive"):
        offsets_enu(np.zeros((1, 3)), np.eye(4)[None], np.zeros((1, 3)), 0.0)
    with pytest.raises(ValueError, match="attitude"):
        offsets_enu(np.zeros((1, 3)), np.eye(4)[None], np.zeros((1, 3)), 1.0, attitude="x")


def test_mean_rotation_of_one_is_itself():
    R = quat_to_matrix(np.array([0.3, 0.5, -0.1, 0.8]))
    np.testing.assert_allclose(mean_rotation(R[None]), R, atol=1e-12)


def test_bearings_run_clockwise_from_north():
    np.testing.assert_allclose(bearing_deg(np.array([0.0, 1, 0, -1]), np.array([1.0, 0, -1, 0])),
                               [0, 90, 180, 270])
