"""Pinhole cameras in the OpenCV convention: x right, y down, z forward.

Poses are cam2world (4, 4), mapping camera coordinates to world. Intrinsics K (3, 3) are
upper triangular with last row (0, 0, 1). Pixel (u, v) = (column, row); integer
coordinates are pixel centres. Depth is the camera-frame z, not the distance along the ray.
"""

from __future__ import annotations

import numpy as np

from wildlift.errors import InputError
from wildlift.geometry.checks import as_array


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """K (3, 3) from focal lengths and principal point, in pixels."""
    return _intrinsics(np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]))


def _intrinsics(K: np.ndarray) -> np.ndarray:
    """K as float64 once it is a pinhole matrix: upper triangular, fx, fy > 0, K[2, 2] = 1."""
    k = as_array(K, "K", (3, 3))
    if k[1, 0] != 0 or k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1:
        raise InputError(f"K must be upper triangular with K[2, 2] = 1, got {k.tolist()}")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise InputError(f"K needs positive focal lengths, got fx={k[0, 0]}, fy={k[1, 1]}")
    return k


def _pose(T: np.ndarray, name: str, shape: tuple = (4, 4)) -> np.ndarray:
    """T as float64 once it is homogeneous: the right shape, last row (0, 0, 0, 1)."""
    t = as_array(T, name, shape)
    if not np.array_equal(t[..., 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], t[..., 3, :].shape)):
        raise InputError(f"{name} must have last row (0, 0, 0, 1)")
    return t


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms T (..., 4, 4): [R^T | -R^T t], exact where inv() is not."""
    t = _pose(T, "T", (..., 4, 4))
    r_inv = np.swapaxes(t[..., :3, :3], -1, -2)
    out = np.zeros_like(t)
    out[..., :3, :3] = r_inv
    out[..., :3, 3] = -(r_inv @ t[..., :3, 3:])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (N, 3) mapped by the transform T (4, 4) from its source frame to its target."""
    t = _pose(T, "T")
    p = as_array(points, "points", (None, 3))
    return p @ t[:3, :3].T + t[:3, 3]


def project(
    points_world: np.ndarray, cam2world: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels uv (N, 2) and depths (N,) of points_world (N, 3) seen by the camera.

    Points with depth <= 0 are at or behind the camera: their uv is meaningless (possibly
    inf or NaN) and the caller decides what to do with them.
    """
    k = _intrinsics(K)
    points_cam = transform_points(invert_pose(cam2world), points_world)
    depth = points_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        normalised = points_cam[:, :2] / depth[:, None]
    uv = normalised @ k[:2, :2].T + k[:2, 2]
    return uv, depth


def _rays(k: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Camera-frame directions (..., 3) with z = 1 through pixels (u, v) of checked K."""
    y = (v - k[1, 2]) / k[1, 1]
    x = (u - k[0, 2] - k[0, 1] * y) / k[0, 0]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def unproject(
    uv: np.ndarray, depth: np.ndarray, cam2world: np.ndarray, K: np.ndarray
) -> np.ndarray:
    """points_world (N, 3) at pixels uv (N, 2) and camera-frame depths (N,)."""
    k = _intrinsics(K)
    pix = as_array(uv, "uv", (None, 2))
    z = as_array(depth, "depth", (pix.shape[0],))
    points_cam = _rays(k, pix[:, 0], pix[:, 1]) * z[:, None]
    return transform_points(cam2world, points_cam)


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Camera-frame rays (H, W, 3) with z = 1 through each pixel centre.

    rays[v, u] passes through column u, row v, so ``depth[v, u] * rays[v, u]`` is that
    pixel's camera-frame point.
    """
    k = _intrinsics(K)
    if not all(isinstance(n, int | np.integer) and n > 0 for n in (width, height)):
        raise InputError(f"image size must be positive integers, got {width}x{height}")
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    return _rays(k, u, v)
