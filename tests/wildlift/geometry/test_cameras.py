"""OpenCV pinhole cameras: projection, unprojection, pixel rays and rigid-pose inversion."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from wildlift.errors import InputError
from wildlift.geometry import (
    intrinsics,
    invert_pose,
    pixel_rays,
    project,
    quat_to_matrix,
    transform_points,
    unproject,
)

PROPERTY = settings(max_examples=50, deadline=None)

quats = hnp.arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(
    lambda q: np.linalg.norm(q) > 0.1
)


@st.composite
def poses(draw) -> np.ndarray:
    """cam2world (4, 4): any rotation, translation within 10 m."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(draw(quats))
    T[:3, 3] = draw(hnp.arrays(np.float64, 3, elements=st.floats(-10, 10)))
    return T


@st.composite
def cameras(draw) -> np.ndarray:
    """K (3, 3) with focal lengths 100-2000 px and principal point within 0-1000 px."""
    f = st.floats(100, 2000)
    c = st.floats(0, 1000)
    return intrinsics(draw(f), draw(f), draw(c), draw(c))


def pixels(n: int) -> st.SearchStrategy[np.ndarray]:
    return hnp.arrays(np.float64, (n, 2), elements=st.floats(-500, 1500))


def depths(n: int) -> st.SearchStrategy[np.ndarray]:
    return hnp.arrays(np.float64, n, elements=st.floats(0.1, 100))


def test_axes_follow_opencv():
    K = intrinsics(500, 400, 320, 240)
    points_cam = np.array([[0.0, 0, 2], [1, 0, 2], [0, 1, 2], [0, 0, -2]])
    uv, depth = project(points_cam, np.eye(4), K)
    np.testing.assert_allclose(uv[:3], [[320, 240], [570, 240], [320, 440]])
    np.testing.assert_allclose(depth, [2, 2, 2, -2])  # behind the camera: depth <= 0


def test_points_behind_the_camera_have_non_positive_depth():
    cam2world = np.eye(4)
    cam2world[:3, 3] = [0, 0, 5]
    _, depth = project([[0.0, 0, 5], [1.0, 2, 1]], cam2world, intrinsics(1, 1, 0, 0))
    assert (depth <= 0).all()


@PROPERTY
@given(poses())
def test_invert_pose_is_the_inverse(T):
    np.testing.assert_allclose(invert_pose(T) @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(T @ invert_pose(T), np.eye(4), atol=1e-12)


def test_invert_pose_batches():
    T = np.tile(np.eye(4), (2, 3, 1, 1))
    T[..., :3, 3] = [1.0, 2, 3]
    inv = invert_pose(T)
    assert inv.shape == (2, 3, 4, 4)
    np.testing.assert_allclose(inv[..., :3, 3], np.broadcast_to([-1.0, -2, -3], (2, 3, 3)))


@PROPERTY
@given(poses(), hnp.arrays(np.float64, (5, 3), elements=st.floats(-10, 10)))
def test_transform_points_matches_homogeneous_product(T, points):
    homogeneous = np.c_[points, np.ones(len(points))] @ T.T
    np.testing.assert_allclose(transform_points(T, points), homogeneous[:, :3], atol=1e-12)


@PROPERTY
@given(poses(), cameras(), pixels(6), depths(6))
def test_project_undoes_unproject(cam2world, K, uv, depth):
    points_world = unproject(uv, depth, cam2world, K)
    uv_back, depth_back = project(points_world, cam2world, K)
    np.testing.assert_allclose(uv_back, uv, atol=1e-6)
    np.testing.assert_allclose(depth_back, depth, rtol=1e-9, atol=1e-9)


@PROPERTY
@given(poses(), cameras(), st.integers(1, 5), st.integers(1, 5), st.data())
def test_pixel_rays_times_depth_is_unproject(cam2world, K, width, height, data):
    depth = data.draw(hnp.arrays(np.float64, (height, width), elements=st.floats(0.1, 100)))
    rays = pixel_rays(K, width, height)
    assert rays.shape == (height, width, 3)
    np.testing.assert_array_equal(rays[..., 2], 1.0)
    points_cam = (depth[..., None] * rays).reshape(-1, 3)
    rows, cols = np.mgrid[0:height, 0:width]
    uv = np.stack([cols.ravel(), rows.ravel()], axis=-1)  # u = column, v = row
    np.testing.assert_allclose(
        transform_points(cam2world, points_cam),
        unproject(uv, depth.ravel(), cam2world, K),
        atol=1e-9,
    )


def test_integer_pixels_are_centres():
    # The principal point's pixel looks straight down the optical axis.
    rays = pixel_rays(intrinsics(100, 100, 2, 1), 5, 3)
    np.testing.assert_array_equal(rays[1, 2], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(rays[1, 3], [0.01, 0.0, 1.0])


@pytest.mark.parametrize(
    "call",
    [
        lambda: intrinsics(0, 100, 0, 0),
        lambda: intrinsics(np.nan, 100, 0, 0),
        lambda: project(np.zeros((2, 2)), np.eye(4), intrinsics(1, 1, 0, 0)),
        lambda: project(np.zeros((2, 3)), np.eye(3), intrinsics(1, 1, 0, 0)),
        lambda: project(np.zeros((2, 3)), np.eye(4), np.eye(3) * 2),
        lambda: unproject(np.zeros((2, 2)), np.ones(3), np.eye(4), intrinsics(1, 1, 0, 0)),
        lambda: invert_pose(np.ones((4, 4))),
        lambda: pixel_rays(intrinsics(1, 1, 0, 0), 0, 4),
        lambda: pixel_rays(intrinsics(1, 1, 0, 0), 2.5, 4),
    ],
)
def test_bad_input_raises_input_error(call):
    with pytest.raises(InputError):
        call()
