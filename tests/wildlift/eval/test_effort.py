"""Geometric acceptance: the yaw error is sign-free and measured about the true up."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from wildlift.eval.effort import acceptable, yaw_error_deg
from wildlift.geometry.rotations import axis_angle_to_matrix, quat_to_matrix

unit_quats = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1)


@settings(max_examples=200, deadline=None)
@given(unit_quats, st.floats(-720, 720), st.booleans())
def test_yaw_error_is_the_turn_about_the_true_up(q, turn_deg, flipped):
    true = quat_to_matrix(np.array(q) / np.linalg.norm(q))
    turn = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), np.radians(turn_deg))
    if flipped:  # a heading flip (front <-> back) is not a geometric error
        turn = turn @ axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), np.pi)
    box = true @ turn
    wrapped = turn_deg % 180.0
    expected = min(wrapped, 180.0 - wrapped)
    got = yaw_error_deg(box[None], true[None])[0]
    assert 0.0 <= got <= 90.0
    assert abs(got - expected) < 1e-5


def test_a_tilt_alone_is_no_yaw_error():
    true = np.eye(3)
    tilt = axis_angle_to_matrix(np.array([0.0, 1.0, 0.0]), np.radians(20))  # pitch the box
    assert yaw_error_deg(tilt[None], true[None])[0] < 1e-9


def test_acceptable_needs_both_thresholds():
    got = acceptable(np.array([0.6, 0.6, 0.4, 0.5]), np.array([5.0, 20.0, 5.0, 15.0]))
    assert got.tolist() == [True, False, False, True]
