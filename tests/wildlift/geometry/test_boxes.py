"""Oriented boxes: corners, faces, face grids, containment and validation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from wildlift.errors import InputError
from wildlift.geometry import FACE_AXES, FACES, OrientedBoxes, quat_to_matrix

PROPERTY = settings(max_examples=50, deadline=None)

# The documented corner order: bit k of corner i is its sign on local axis k (0 = negative).
CORNER_SIGNS = np.array([[1 if i >> k & 1 else -1 for k in range(3)] for i in range(8)])


@st.composite
def boxes(draw) -> OrientedBoxes:
    """3 boxes: centres within 10 m, sides 0.1-5 m, any orientation (unnormalised).

    A fixed batch size keeps hypothesis fast and always exercises the batch axis.
    """
    center = draw(hnp.arrays(np.float64, (3, 3), elements=st.floats(-10, 10)))
    dims = draw(hnp.arrays(np.float64, (3, 3), elements=st.floats(0.1, 5)))
    quat = draw(hnp.arrays(np.float64, (3, 4), elements=st.floats(-1, 1)))
    # Near-zero draws become the identity rather than rejections, which would cost more.
    quat[np.linalg.norm(quat, axis=1) < 0.1] = [1.0, 0, 0, 0]
    return OrientedBoxes(center, dims, quat)


def one_box(dims=(4.0, 2.0, 1.0)) -> OrientedBoxes:
    return OrientedBoxes(np.zeros((1, 3)), np.array([dims]), np.array([[1.0, 0, 0, 0]]))


def test_corner_order_follows_index_bits():
    expected = [
        [-2, -1, -0.5],
        [2, -1, -0.5],
        [-2, 1, -0.5],
        [2, 1, -0.5],
        [-2, -1, 0.5],
        [2, -1, 0.5],
        [-2, 1, 0.5],
        [2, 1, 0.5],
    ]
    np.testing.assert_array_equal(one_box().corners()[0], expected)
    np.testing.assert_array_equal(CORNER_SIGNS * [2.0, 1.0, 0.5], expected)


def test_faces_are_named_by_outward_local_axis():
    box = one_box()
    centers = dict(zip(FACES, box.face_centers()[0], strict=True))
    np.testing.assert_array_equal(centers["front"], [2, 0, 0])
    np.testing.assert_array_equal(centers["left"], [0, 1, 0])
    np.testing.assert_array_equal(centers["bottom"], [0, 0, -0.5])
    for f, name in enumerate(FACES):
        axis, sign = FACE_AXES[name]
        np.testing.assert_array_equal(box.face_normals()[0, f], sign * np.eye(3)[axis])


def own_local(b: OrientedBoxes, points_world: np.ndarray) -> np.ndarray:
    """points_world (N, K, 3), box i's points in box i's local frame: (N, K, 3)."""
    local = b.to_local(points_world.reshape(-1, 3)).reshape(len(b), len(b), -1, 3)
    return local[np.arange(len(b)), np.arange(len(b))]


@PROPERTY
@given(boxes())
def test_corners_lie_on_three_faces_each(b):
    corners = b.corners()
    assert corners.shape == (len(b), 8, 3)
    half = b.dims[:, None] / 2
    np.testing.assert_allclose(own_local(b, corners), half * CORNER_SIGNS, atol=1e-9)
    # Signed distance to each face plane: zero on the three faces a corner touches,
    # negative (inside) for the other three.
    offsets = corners[:, :, None] - b.face_centers()[:, None]
    dist = np.einsum("ncfk,nfk->ncf", offsets, b.face_normals())
    assert (np.isclose(dist, 0, atol=1e-9).sum(axis=-1) == 3).all()
    assert (dist <= 1e-9).all()


@PROPERTY
@given(boxes())
def test_face_normals_are_unit_and_point_away_from_the_centre(b):
    normals = b.face_normals()
    np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0, atol=1e-12)
    outward = np.einsum("nfk,nfk->nf", b.face_centers() - b.center[:, None], normals)
    axes = [FACE_AXES[f][0] for f in FACES]
    np.testing.assert_allclose(outward, b.dims[:, axes] / 2, atol=1e-9)


@PROPERTY
@given(boxes())
def test_face_corners_are_the_box_corners_on_each_face_in_cyclic_order(b):
    quads = b.face_corners()
    assert quads.shape == (len(b), 6, 4, 3)
    corners = b.corners()
    for f, name in enumerate(FACES):
        axis, sign = FACE_AXES[name]
        on_face = [i for i in range(8) if (i >> axis & 1) == (sign > 0)]
        for n in range(len(b)):
            expected = np.sort(np.round(corners[n, on_face], 8), axis=0)
            np.testing.assert_allclose(np.sort(np.round(quads[n, f], 8), axis=0), expected,
                                       atol=1e-7)
        np.testing.assert_allclose(quads[:, f].mean(axis=1), b.face_centers()[:, f],
                                   atol=1e-9)
        # Cyclic: opposite edges are parallel and equal (a rectangle, not a bow tie).
        np.testing.assert_allclose(quads[:, f, 1] - quads[:, f, 0],
                                   quads[:, f, 2] - quads[:, f, 3], atol=1e-9)


@PROPERTY
@given(boxes(), st.integers(1, 8))
def test_face_grid_lies_on_each_face_within_its_extent(b, n):
    grid = b.face_grid(n)
    assert grid.shape == (len(b), 6, n * n, 3)
    np.testing.assert_allclose(grid.mean(axis=2), b.face_centers(), atol=1e-9)
    local = own_local(b, grid).reshape(len(b), 6, n * n, 3)
    half = b.dims[:, None] / 2
    for f, name in enumerate(FACES):
        axis, sign = FACE_AXES[name]
        np.testing.assert_allclose(local[:, f, :, axis] - sign * half[..., axis], 0, atol=1e-9)
        tangent = [a for a in range(3) if a != axis]
        # Cell centres: inside the face by half a cell, one per cell of the n x n grid.
        cells = (local[:, f][..., tangent] / (2 * half[..., tangent]) + 0.5) * n - 0.5
        np.testing.assert_allclose(cells, np.round(cells), atol=1e-6)
        assert ((cells > -0.5) & (cells < n - 0.5)).all()
        assert all(len(np.unique(np.round(c), axis=0)) == n * n for c in cells)


def test_face_grid_is_the_papers_eight_by_eight_default():
    grid = one_box().face_grid()
    assert grid.shape == (1, 6, 64, 3)
    # Front face cells run over y (slow) then z (fast).
    np.testing.assert_allclose(grid[0, 0, :2], [[2, -0.875, -0.4375], [2, -0.875, -0.3125]])


@PROPERTY
@given(boxes())
def test_contains_corners_shrunk_but_not_expanded(b):
    offsets = b.corners() - b.center[:, None]
    rows = np.arange(len(b))
    for scale, inside in [(0.99, True), (1.01, False)]:
        points = (b.center[:, None] + scale * offsets).reshape(-1, 3)
        own = b.contains(points).reshape(len(b), len(b), 8)[rows, rows]
        assert (own == inside).all()
    assert b.contains(b.center)[rows, rows].all()
    assert b.contains(np.zeros((0, 3))).shape == (len(b), 0)


@PROPERTY
@given(boxes())
def test_from_matrices_round_trips(b):
    again = OrientedBoxes.from_matrices(b.center, b.dims, b.rotation)
    np.testing.assert_allclose(again.rotation, b.rotation, atol=1e-12)
    np.testing.assert_allclose(again.corners(), b.corners(), atol=1e-9)
    assert (again.quat_wxyz[:, 0] >= 0).all()


@PROPERTY
@given(boxes())
def test_quaternions_are_stored_unit_and_read_only(b):
    np.testing.assert_allclose(np.linalg.norm(b.quat_wxyz, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(b.rotation, quat_to_matrix(b.quat_wxyz), atol=1e-15)
    with pytest.raises(ValueError):
        b.center[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        b.dims = b.dims  # type: ignore[misc]


def test_indexing_keeps_the_batch_axis():
    b = OrientedBoxes(
        np.arange(9.0).reshape(3, 3), np.ones((3, 3)), np.tile([1.0, 0, 0, 0], (3, 1))
    )
    assert len(b) == 3
    np.testing.assert_array_equal(b[-1].center, [[6, 7, 8]])
    np.testing.assert_array_equal(b[1:].center[:, 0], [3, 6])
    np.testing.assert_array_equal(b[np.array([True, False, True])].center[:, 0], [0, 6])
    assert len(b[np.zeros(3, bool)]) == 0
    assert b[np.zeros(3, bool)].corners().shape == (0, 8, 3)
    with pytest.raises(IndexError):
        b[3]


GOOD = {"center": np.zeros((2, 3)), "dims": np.ones((2, 3)), "quat_wxyz": np.eye(4)[:2]}


@pytest.mark.parametrize(
    "field, value",
    [
        ("center", np.zeros(3)),
        ("center", np.zeros((2, 2))),
        ("dims", np.ones((3, 3))),
        ("dims", np.array([[1.0, 1, 0], [1, 1, 1]])),
        ("dims", np.array([[1.0, 1, -1], [1, 1, 1]])),
        ("dims", np.array([[1.0, 1, np.nan], [1, 1, 1]])),
        ("center", np.array([[0.0, np.inf, 0], [0, 0, 0]])),
        ("quat_wxyz", np.zeros((2, 4))),
        ("quat_wxyz", np.ones((2, 3))),
        ("quat_wxyz", np.full((2, 4), np.nan)),
    ],
)
def test_invalid_boxes_raise_input_error(field, value):
    with pytest.raises(InputError):
        OrientedBoxes(**{**GOOD, field: value})


def test_from_matrices_rejects_non_rotations():
    with pytest.raises(InputError):
        OrientedBoxes.from_matrices(np.zeros((1, 3)), np.ones((1, 3)), 2 * np.eye(3)[None])
    with pytest.raises(InputError):
        OrientedBoxes.from_matrices(np.zeros((1, 3)), np.ones((1, 3)), np.eye(3))


@pytest.mark.parametrize("n", [0, -1, 2.0])
def test_face_grid_needs_a_positive_integer(n):
    with pytest.raises(InputError):
        one_box().face_grid(n)
