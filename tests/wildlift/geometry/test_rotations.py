"""Quaternions (wxyz), matrices and slerp agree with each other and with scipy (xyzw)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation, Slerp

from wildlift.errors import InputError
from wildlift.geometry import (
    axis_angle_to_matrix,
    is_rotation,
    matrix_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
    slerp,
    wxyz_to_xyzw,
    xyzw_to_wxyz,
)

PROPERTY = settings(max_examples=50, deadline=None)

quats = hnp.arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(
    lambda q: np.linalg.norm(q) > 0.1
)
unit_quats = quats.map(lambda q: q / np.linalg.norm(q))
quat_batches = hnp.arrays(
    np.float64, st.tuples(st.integers(1, 5), st.just(4)), elements=st.floats(-1, 1)
).filter(lambda q: (np.linalg.norm(q, axis=-1) > 0.1).all())
axes = hnp.arrays(np.float64, 3, elements=st.floats(-1, 1)).filter(
    lambda a: np.linalg.norm(a) > 0.1
)
# Angles near pi are where naive matrix-to-quaternion formulas divide by ~0.
angles = st.one_of(st.floats(-np.pi, np.pi), st.floats(np.pi - 1e-6, np.pi))


def same_rotation(a: np.ndarray, b: np.ndarray, atol: float = 1e-9) -> bool:
    """Unit quaternions a, b (..., 4) are the same rotation (q and -q are)."""
    return bool(np.allclose(np.abs(np.sum(a * b, axis=-1)), 1.0, atol=atol))


def test_order_conversion_is_a_fixed_permutation():
    q = np.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(wxyz_to_xyzw(q), [2.0, 3.0, 4.0, 1.0])
    np.testing.assert_array_equal(xyzw_to_wxyz(wxyz_to_xyzw(q)), q)


def test_identity_and_known_rotation():
    np.testing.assert_allclose(quat_to_matrix([1.0, 0, 0, 0]), np.eye(3))
    # 90 degrees about +z sends x to y.
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(quat_to_matrix(q) @ [1.0, 0, 0], [0, 1, 0], atol=1e-15)


@PROPERTY
@given(quat_batches)
def test_quat_to_matrix_matches_scipy_and_is_a_rotation(q):
    R = quat_to_matrix(q)
    assert R.shape == (len(q), 3, 3)
    assert is_rotation(R)
    np.testing.assert_allclose(R, Rotation.from_quat(wxyz_to_xyzw(q)).as_matrix(), atol=1e-12)


@PROPERTY
@given(quat_batches)
def test_matrix_to_quat_round_trips_to_the_canonical_sign(q):
    unit = quat_normalize(q)
    back = matrix_to_quat(quat_to_matrix(q))
    assert (back[:, 0] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(back, axis=-1), 1.0, atol=1e-12)
    assert same_rotation(back, unit)
    canonical = np.where(unit[:, :1] < 0, -unit, unit)
    clear = np.abs(unit[:, 0]) > 1e-6  # at w = 0 both signs are canonical
    np.testing.assert_allclose(back[clear], canonical[clear], atol=1e-9)


@PROPERTY
@given(axes, angles)
def test_matrix_to_quat_matches_scipy_near_half_turns(axis, angle):
    R = axis_angle_to_matrix(axis, angle)
    ours = matrix_to_quat(R)
    theirs = xyzw_to_wxyz(Rotation.from_matrix(R).as_quat())
    assert same_rotation(ours, theirs)
    np.testing.assert_allclose(quat_to_matrix(ours), R, atol=1e-12)


@PROPERTY
@given(axes, angles)
def test_axis_angle_matches_scipy_rotvec(axis, angle):
    rotvec = axis / np.linalg.norm(axis) * angle
    np.testing.assert_allclose(
        axis_angle_to_matrix(axis, angle), Rotation.from_rotvec(rotvec).as_matrix(), atol=1e-12
    )


def test_axis_angle_broadcasts_over_leading_dims():
    R = axis_angle_to_matrix([0.0, 0.0, 1.0], np.linspace(0, np.pi, 5))
    assert R.shape == (5, 3, 3)
    np.testing.assert_allclose(R[-1] @ [1.0, 0, 0], [-1, 0, 0], atol=1e-15)


@PROPERTY
@given(quats, quats)
def test_quat_multiply_matches_matrix_product_and_scipy(a, b):
    ab = quat_multiply(a, b)
    np.testing.assert_allclose(
        quat_to_matrix(ab), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12
    )
    scipy_ab = Rotation.from_quat(wxyz_to_xyzw(a)) * Rotation.from_quat(wxyz_to_xyzw(b))
    assert same_rotation(quat_normalize(ab), xyzw_to_wxyz(scipy_ab.as_quat()))


@PROPERTY
@given(unit_quats)
def test_conjugate_is_the_inverse(q):
    np.testing.assert_allclose(quat_multiply(q, quat_conjugate(q)), [1.0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(quat_conjugate(q)), quat_to_matrix(q).T, atol=1e-12)


@PROPERTY
@given(unit_quats, unit_quats)
def test_slerp_endpoints_and_midpoint(q0, q1):
    np.testing.assert_allclose(slerp(q0, q1, 0.0), q0, atol=1e-12)
    assert same_rotation(slerp(q0, q1, 1.0), q1)
    mid = slerp(q0, q1, 0.5)
    # The midpoint is equally far (in rotation angle) from both ends, on the short arc.
    d0, d1 = abs(np.dot(mid, q0)), abs(np.dot(mid, q1))
    np.testing.assert_allclose(d0, d1, atol=1e-9)
    assert d0 >= np.cos(np.pi / 4) - 1e-12


@PROPERTY
@given(unit_quats, unit_quats, hnp.arrays(np.float64, st.integers(1, 6), elements=st.floats(0, 1)))
def test_slerp_matches_scipy_and_stays_unit(q0, q1, t):
    ours = slerp(q0, q1, t)
    assert ours.shape == (len(t), 4)
    np.testing.assert_allclose(np.linalg.norm(ours, axis=-1), 1.0, atol=1e-12)
    assume(abs(np.dot(q0, q1)) > 1e-6)  # half a turn apart, both ways round are shortest
    ends = Rotation.from_quat(wxyz_to_xyzw(np.stack([q0, q1])))
    theirs = xyzw_to_wxyz(Slerp([0.0, 1.0], ends)(t).as_quat())
    assert same_rotation(ours, theirs, atol=1e-8)


@PROPERTY
@given(unit_quats, st.floats(0, 1e-9), st.floats(0, 1))
def test_slerp_is_stable_between_nearly_identical_quaternions(q, nudge, t):
    q1 = quat_normalize(q + nudge)
    out = slerp(q, q1, t)
    assert np.isfinite(out).all()
    np.testing.assert_allclose(np.linalg.norm(out), 1.0, atol=1e-12)
    np.testing.assert_allclose(out, q, atol=1e-8)
    np.testing.assert_allclose(slerp(q, -q, t), q, atol=1e-12)  # -q is q, not a full turn


def test_slerp_broadcasts_batches_against_times():
    q0 = np.tile([1.0, 0, 0, 0], (3, 1))
    q1 = np.tile([0.0, 0, 0, 1], (3, 1))
    t = np.linspace(0, 1, 5)[:, None]
    out = slerp(q0, q1, t)
    assert out.shape == (5, 3, 4)
    np.testing.assert_allclose(out[2, 0], [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)


def test_is_rotation_rejects_reflections_scales_and_junk():
    assert is_rotation(np.eye(3))
    assert not is_rotation(np.diag([1.0, 1.0, -1.0]))
    assert not is_rotation(1.01 * np.eye(3))
    assert not is_rotation(np.eye(4))
    assert not is_rotation(np.full((3, 3), np.nan))


@pytest.mark.parametrize(
    "call",
    [
        lambda: quat_to_matrix([0.0, 0.0, 0.0, 0.0]),
        lambda: quat_to_matrix([1.0, 0.0, 0.0]),
        lambda: quat_to_matrix([np.nan, 0.0, 0.0, 1.0]),
        lambda: quat_normalize(np.zeros((2, 4))),
        lambda: matrix_to_quat(np.eye(4)),
        lambda: wxyz_to_xyzw(np.zeros(3)),
        lambda: slerp([1.0, 0, 0, 0], [0.0, 0, 0, 0], 0.5),
        lambda: axis_angle_to_matrix([0.0, 0.0, 0.0], 1.0),
        lambda: quat_multiply([1.0, 0, 0, 0], "abcd"),
    ],
)
def test_bad_input_raises_input_error(call):
    with pytest.raises(InputError):
        call()
