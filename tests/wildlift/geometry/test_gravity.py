"""Gravity from the gimbal: the ground normal in DJI camera axes and up in any
reconstruction gauge."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from wildlift.geometry import quat_to_matrix
from wildlift.geometry.gravity import ground_normal_cam, up_world
from wildlift.sim.drone import gimbal_to_rotation

PROPERTY = settings(max_examples=40, deadline=None)

rotations = hnp.arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(
    lambda q: np.linalg.norm(q) > 0.1
).map(quat_to_matrix)


@given(yaw=st.floats(-180, 180), pitch=st.floats(-90, 30), roll=st.floats(-10, 10))
@PROPERTY
def test_ground_normal_is_gravity_in_dji_camera_axes(yaw, pitch, roll):
    gravity_cam = gimbal_to_rotation(yaw, pitch, roll).T @ np.array([0.0, 0.0, -1.0])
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
    cam2world[:3, :3] = gauge @ gimbal_to_rotation(yaw, pitch, roll)
    cam2world[:3, 3] = [4.0, -2.0, 7.0]
    assert np.allclose(up_world(cam2world, pitch, roll), gauge[:, 2], atol=1e-12)
