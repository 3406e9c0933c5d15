"""Gravity from the gimbal: the ground normal in DJI camera axes and up in any
reconstruction gauge."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from wildlift.geometry import quat_to_matrix
from wildlift.geometry.gravity import cam2enu_rotation, ground_normal_cam, up_world

PROPERTY = settings(max_examples=40, deadline=None)

rotations = hnp.arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(
    lambda q: np.linalg.norm(q) > 0.1
).map(quat_to_matrix)


@given(yaw=st.floats(-180, 180), pitch=st.floats(-90, 30), roll=st.floats(-10, 10))
@PROPERTY
def test_ground_normal_is_gravity_in_dji_camera_axes(yaw, pitch, roll):
    gravity_cam = cam2enu_rotation(yaw, pitch, roll).T @ np.array([0.0, 0.0, -1.0])
    assert np.allclose(ground_normal_cam(pitch, roll), gravity_cam, atol=1e-12)


@given(pitch=st.floats(-90, 30))
@PROPERTY
def test_ground_normal_is_the_papers_equation_2_at_zero_roll(pitch):
    p = np.radians(pitch)
    assert np.allclose(ground_normal_cam(pitch, 0.0), [0.0, np.cos(p), -np.sin(p)], atol=1e-15)


def test_ground_normal_broadcasts_over_frames():
    n = ground_normal_cam(np.array([-90.0, -45.0, 0.0]), 0.0)
    assert n.shape == (3, 3)
    assert np.allclose(n, [[0, 0, 1], [0, np.sqrt(0.5), np.sqrt(0.5)], [0, 1, 0]], atol=1e-15)


@given(yaw=st.floats(-180, 180), pitch=st.floats(-90, 0), roll=st.floats(-5, 5), gauge=rotations)
@PROPERTY
def test_up_world_is_up_in_any_reconstruction_gauge(yaw, pitch, roll, gauge):
    # The reconstruction world is ENU turned by an unknown gauge rotation.
    cam2world = np.eye(4)
    cam2world[:3, :3] = gauge @ cam2enu_rotation(yaw, pitch, roll)
    cam2world[:3, 3] = [4.0, -2.0, 7.0]
    assert np.allclose(up_world(cam2world, pitch, roll), gauge[:, 2], atol=1e-12)


@PROPERTY
@given(yaw=st.floats(-180, 180), pitch=st.floats(-89, 30), roll=st.floats(-20, 20))
def test_cam2enu_is_a_rotation_whose_view_bears_the_yaw(yaw, pitch, roll):
    R = cam2enu_rotation(yaw, pitch, roll)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    view = R[:, 2]
    bearing = np.degrees(np.arctan2(view[0], view[1]))  # clockwise from north
    assert abs((bearing - yaw + 180) % 360 - 180) < 1e-6
    assert np.degrees(np.arcsin(view[2])) == pytest.approx(pitch, abs=1e-6)
    # Gravity in camera axes is the ground normal the fit uses.
    np.testing.assert_allclose(R.T @ [0.0, 0.0, -1.0], ground_normal_cam(pitch, roll),
                               atol=1e-12)


def test_cam2enu_roll_puts_the_right_side_down():
    right = cam2enu_rotation(0.0, 0.0, 10.0)[:, 0]  # camera +x, level gimbal facing north
    assert right[0] > 0.9 and right[2] < 0
