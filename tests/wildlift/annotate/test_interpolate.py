"""Keyframe interpolation: LERP for centres and dims, SLERP for rotations (Equation 4)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation, Slerp

from wildlift.annotate.interpolate import interpolate_boxes, keyframe_fill, lerp
from wildlift.errors import InputError
from wildlift.geometry import quat_to_matrix, wxyz_to_xyzw

PROPERTY = settings(max_examples=50, deadline=None)

unit_quats = hnp.arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(
    lambda q: np.linalg.norm(q) > 0.1
).map(lambda q: q / np.linalg.norm(q))
vectors = hnp.arrays(np.float64, 3, elements=st.floats(-100, 100))
positive = hnp.arrays(np.float64, 3, elements=st.floats(0.1, 10))
alphas = st.floats(0, 1)


def rotation_angle(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Angle (...) in radians of the rotation between unit quaternions (..., 4)."""
    dot = np.clip(np.abs(np.sum(q0 * q1, axis=-1)), 0, 1)
    return 2 * np.arccos(dot)


def same_rotation(q0: np.ndarray, q1: np.ndarray) -> bool:
    return np.allclose(quat_to_matrix(q0), quat_to_matrix(q1), atol=1e-9)


@given(a=vectors, b=vectors)
@PROPERTY
def test_lerp_hits_both_endpoints(a, b):
    assert np.array_equal(lerp(a, b, 0.0), a)
    assert np.allclose(lerp(a, b, 1.0), b, rtol=0, atol=1e-12)
    assert np.allclose(lerp(a, b, 0.5), (a + b) / 2, atol=1e-12)


@given(c0=vectors, d0=positive, q0=unit_quats, c1=vectors, d1=positive, q1=unit_quats)
@PROPERTY
def test_interpolated_boxes_hit_both_keyframes(c0, d0, q0, c1, d1, q1):
    center, dims, quat = interpolate_boxes(c0, d0, q0, c1, d1, q1, np.array([0.0, 1.0]))
    assert np.allclose(center, [c0, c1], atol=1e-12)
    assert np.allclose(dims, [d0, d1], atol=1e-12)
    assert same_rotation(quat[0], q0) and same_rotation(quat[1], q1)


@given(q0=unit_quats, q1=unit_quats, alpha=hnp.arrays(np.float64, 7, elements=alphas))
@PROPERTY
def test_slerp_stays_unit_norm(q0, q1, alpha):
    _, _, quat = interpolate_boxes(np.zeros(3), np.ones(3), q0, np.zeros(3), np.ones(3), q1, alpha)
    assert quat.shape == (7, 4)
    assert np.allclose(np.linalg.norm(quat, axis=-1), 1.0, atol=1e-12)


@given(q0=unit_quats, q1=unit_quats)
@PROPERTY
def test_slerp_turns_at_constant_speed_along_the_shorter_arc(q0, q1):
    samples = np.linspace(0, 1, 9)
    _, _, quat = interpolate_boxes(np.zeros(3), np.ones(3), q0, np.zeros(3), np.ones(3), q1,
                                   samples)
    steps = rotation_angle(quat[:-1], quat[1:])
    total = rotation_angle(q0, q1)  # the shorter arc: at most pi
    assert total <= np.pi + 1e-12
    assert np.allclose(steps, total / 8, atol=1e-6)
    assert steps.sum() <= np.pi + 1e-6


@given(q0=unit_quats, q1=unit_quats, alpha=hnp.arrays(np.float64, 5, elements=alphas))
@PROPERTY
def test_slerp_agrees_with_scipy(q0, q1, alpha):
    # Rotations half a turn apart have two shortest arcs, and either is right.
    assume(abs(float(np.dot(q0, q1))) > 1e-6)
    reference = Slerp([0.0, 1.0], Rotation.from_quat(wxyz_to_xyzw(np.stack([q0, q1]))))(alpha)
    _, _, quat = interpolate_boxes(np.zeros(3), np.ones(3), q0, np.zeros(3), np.ones(3), q1, alpha)
    assert np.allclose(quat_to_matrix(quat), reference.as_matrix(), atol=1e-8)


@given(quats=hnp.arrays(np.float64, (3, 4), elements=st.floats(-1, 1)).filter(
    lambda q: (np.linalg.norm(q, axis=1) > 0.1).all()), seed=st.integers(0, 2**32 - 1))
@PROPERTY
def test_keyframe_fill_interpolates_strictly_between_consecutive_keyframes(quats, seed):
    rng = np.random.default_rng(seed)
    key_frames = [3, 10, 30]
    centers, dims = rng.uniform(-5, 5, (3, 3)), rng.uniform(0.5, 3, (3, 3))
    keyframes = [(f, c, d, q) for f, c, d, q in zip(key_frames, centers, dims, quats, strict=True)]
    frames = np.arange(0, 40)
    filled = keyframe_fill(frames, keyframes)
    expected = [f for f in frames if 3 < f < 10 or 10 < f < 30]
    assert filled.frames.tolist() == expected and filled.frames.dtype == frames.dtype
    for k, (t1, t2) in enumerate([(3, 10), (10, 30)]):
        inside = (filled.frames > t1) & (filled.frames < t2)
        alpha = (filled.frames[inside] - t1) / (t2 - t1)
        center, size, quat = interpolate_boxes(centers[k], dims[k], quats[k], centers[k + 1],
                                               dims[k + 1], quats[k + 1], alpha)
        assert np.allclose(filled.center[inside], center)
        assert np.allclose(filled.dims[inside], size)
        assert np.allclose(filled.quat_wxyz[inside], quat)


def test_keyframe_fill_needs_two_sorted_keyframes():
    key = (5, np.zeros(3), np.ones(3), np.array([1.0, 0, 0, 0]))
    assert len(keyframe_fill(np.arange(10), [key]).frames) == 0
    with pytest.raises(InputError, match="increasing"):
        keyframe_fill(np.arange(10), [key, key])
