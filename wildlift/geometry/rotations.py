"""Rotations as unit quaternions (wxyz) and 3x3 matrices.

Our quaternions are wxyz (scalar first). scipy and Rerun use xyzw; `wxyz_to_xyzw` and
`xyzw_to_wxyz` are the only places the order changes.
"""

from __future__ import annotations

import numpy as np

from wildlift.errors import InputError
from wildlift.geometry.checks import as_array

# Below this angle between two quaternions slerp's sine ratio loses precision; linear
# interpolation (then normalising) agrees with it there to far below float64 resolution.
_SLERP_LINEAR_BELOW = 1e-6


def wxyz_to_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """Reorder quaternions (..., 4) from wxyz (ours) to xyzw (scipy, Rerun)."""
    return as_array(q_wxyz, "q_wxyz", (..., 4))[..., [1, 2, 3, 0]]


def xyzw_to_wxyz(q_xyzw: np.ndarray) -> np.ndarray:
    """Reorder quaternions (..., 4) from xyzw (scipy, Rerun) to wxyz (ours)."""
    return as_array(q_xyzw, "q_xyzw", (..., 4))[..., [3, 0, 1, 2]]


def quat_normalize(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) wxyz; InputError on a zero-norm quaternion."""
    q = as_array(q_wxyz, "q_wxyz", (..., 4))
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if (norm <= 0).any():
        raise InputError("q_wxyz has a zero-norm quaternion")
    return q / norm


def quat_conjugate(q_wxyz: np.ndarray) -> np.ndarray:
    """Conjugates (..., 4) wxyz: the inverse rotation for unit quaternions."""
    return as_array(q_wxyz, "q_wxyz", (..., 4)) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_multiply(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton product a * b (..., 4) wxyz, broadcasting: rotating by b, then by a."""
    a = as_array(a_wxyz, "a_wxyz", (..., 4))
    b = as_array(b_wxyz, "b_wxyz", (..., 4))
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) wxyz, normalised first."""
    w, x, y, z = np.moveaxis(quat_normalize(q_wxyz), -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) wxyz of rotation matrices R (..., 3, 3), with w >= 0.

    R should be a rotation (see `is_rotation`); this does not check, and other input
    gives a unit quaternion of no particular meaning.

    Shepperd's method: of the four ways to read the quaternion off R, each matrix takes
    the one dividing by its largest component, so none loses precision near 180 degrees.
    """
    m = as_array(R, "R", (..., 3, 3))
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # Row i is 4 * q_i * q; its i-th entry 4 * q_i**2 picks the best-conditioned row.
    candidates = np.stack(
        [
            np.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], axis=-1),
            np.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], axis=-1),
            np.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], axis=-1),
            np.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], axis=-1),
        ],
        axis=-2,
    )
    best = np.argmax(np.diagonal(candidates, axis1=-2, axis2=-1), axis=-1)
    q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def slerp(q0_wxyz: np.ndarray, q1_wxyz: np.ndarray, t: float | np.ndarray) -> np.ndarray:
    """Spherical interpolation from q0 (t = 0) to q1 (t = 1), wxyz, along the shorter arc.

    q0, q1 (..., 4) and t (...) broadcast; the result (..., 4) is unit norm. At t = 1 it
    is q1 or -q1 (the same rotation), whichever is nearer q0.
    """
    q0 = quat_normalize(q0_wxyz)
    q1 = quat_normalize(q1_wxyz)
    t = as_array(t, "t", (...,))[..., None]
    q1 = np.where(np.sum(q0 * q1, axis=-1, keepdims=True) < 0, -q1, q1)
    # atan2 of chord lengths stays accurate for tiny angles, where arccos(dot) does not.
    omega = 2 * np.arctan2(
        np.linalg.norm(q1 - q0, axis=-1, keepdims=True),
        np.linalg.norm(q1 + q0, axis=-1, keepdims=True),
    )
    linear = omega < _SLERP_LINEAR_BELOW
    sin_omega = np.where(linear, 1.0, np.sin(omega))
    w0 = np.where(linear, 1 - t, np.sin((1 - t) * omega) / sin_omega)
    w1 = np.where(linear, t, np.sin(t * omega) / sin_omega)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def axis_angle_to_matrix(axis: np.ndarray, angle: float | np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) by ``angle`` (...) radians about ``axis`` (..., 3) (Rodrigues).

    The axis is normalised; right-handed: a positive angle turns x towards y about +z.
    """
    a = as_array(axis, "axis", (..., 3))
    theta = as_array(angle, "angle", (...,))
    norm = np.linalg.norm(a, axis=-1, keepdims=True)
    if (norm <= 0).any():
        raise InputError("axis has a zero-length vector")
    x, y, z = np.moveaxis(a / norm, -1, 0)
    zero = np.zeros_like(x)
    k = np.stack(
        [np.stack(row, axis=-1) for row in [[zero, -z, y], [z, zero, -x], [-y, x, zero]]],
        axis=-2,
    )
    s = np.sin(theta)[..., None, None]
    c = np.cos(theta)[..., None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def is_rotation(R: np.ndarray, atol: float = 1e-6) -> bool:
    """Whether every R (..., 3, 3) is orthonormal with determinant +1, within ``atol``.

    Anything else, a wrong shape or NaN included, is simply not a rotation.
    """
    m = np.asarray(R, dtype=np.float64)
    if m.ndim < 2 or m.shape[-2:] != (3, 3) or not np.isfinite(m).all():
        return False
    gram = np.swapaxes(m, -1, -2) @ m
    return bool(
        np.allclose(gram, np.eye(3), rtol=0, atol=atol)
        and np.allclose(np.linalg.det(m), 1.0, rtol=0, atol=atol)
    )
