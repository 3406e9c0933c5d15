"""Oriented 3D boxes: centre, dimensions (l, w, h) and a rotation from box-local to world.

Box-local axes: x is the length (heading), y the width, z the height (up). Faces are named
by their outward local axis: front +x, back -x, left +y, right -y, top +z, bottom -z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wildlift.errors import InputError
from wildlift.geometry.checks import as_array
from wildlift.geometry.rotations import is_rotation, matrix_to_quat, quat_to_matrix

FACES = ("front", "back", "left", "right", "top", "bottom")
FACE_AXES = {
    "front": (0, +1),
    "back": (0, -1),
    "left": (1, +1),
    "right": (1, -1),
    "top": (2, +1),
    "bottom": (2, -1),
}
"""Each face's outward normal as (box-local axis index, sign)."""

# Corner i's sign on local axis k is bit k of i (0: -1, 1: +1); bit 0 is x, 1 y, 2 z.
_CORNER_SIGNS = np.array([[(i >> k & 1) * 2 - 1 for k in range(3)] for i in range(8)], float)
# Face f's outward normal in box-local coordinates, FACES order.
_FACE_SIGNS = np.array([np.eye(3)[FACE_AXES[face][0]] * FACE_AXES[face][1] for face in FACES])


def _read_only(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a.flags.writeable = False
    return a


def unit_face_grid(n: int) -> np.ndarray:
    """Cell centres (6, n*n, 3) on the faces of the unit cube [-1/2, 1/2]^3, FACES order."""
    cells = (np.arange(n) + 0.5) / n - 0.5
    first, second = (g.ravel() for g in np.meshgrid(cells, cells, indexing="ij"))
    grid = np.empty((len(FACES), n * n, 3))
    for f, name in enumerate(FACES):
        axis, sign = FACE_AXES[name]
        tangent = [a for a in range(3) if a != axis]
        grid[f, :, axis] = 0.5 * sign
        grid[f, :, tangent[0]] = first
        grid[f, :, tangent[1]] = second
    return grid


def _unit_face_corners() -> np.ndarray:
    """Corners (6, 4, 3) of each face of the unit cube, FACES order. On each face they run
    (-,-), (+,-), (+,+), (-,+) over its two tangent axes (lower index first), so edges
    0-1 and 3-2 run along the first tangent axis and 1-2, 0-3 along the second."""
    corners = np.empty((len(FACES), 4, 3))
    for f, name in enumerate(FACES):
        axis, sign = FACE_AXES[name]
        first, second = (a for a in range(3) if a != axis)
        corners[f, :, axis] = 0.5 * sign
        corners[f, :, first] = [-0.5, 0.5, 0.5, -0.5]
        corners[f, :, second] = [-0.5, -0.5, 0.5, 0.5]
    return corners


_FACE_CORNERS = _unit_face_corners()


@dataclass(frozen=True, eq=False)  # field-wise == on arrays has no single truth value
class OrientedBoxes:
    """N oriented boxes in the world frame. Arrays are float64 copies, read-only."""

    center: np.ndarray
    """(N, 3) box centres, world frame."""
    dims: np.ndarray
    """(N, 3) (length, width, height) along box-local x, y, z; all > 0."""
    quat_wxyz: np.ndarray
    """(N, 4) unit quaternions wxyz rotating box-local to world (normalised on creation)."""

    def __post_init__(self) -> None:
        center = as_array(self.center, "center", (None, 3))
        n = center.shape[0]
        dims = as_array(self.dims, "dims", (n, 3))
        quat = as_array(self.quat_wxyz, "quat_wxyz", (n, 4))
        if (dims <= 0).any():
            raise InputError(f"dims must be > 0, got minimum {dims.min()}")
        norm = np.linalg.norm(quat, axis=1, keepdims=True)
        if (norm <= 0).any():
            raise InputError("quat_wxyz has a zero-norm quaternion")
        object.__setattr__(self, "center", _read_only(center))
        object.__setattr__(self, "dims", _read_only(dims))
        object.__setattr__(self, "quat_wxyz", _read_only(quat / norm))

    @classmethod
    def from_matrices(cls, center: np.ndarray, dims: np.ndarray, R: np.ndarray) -> OrientedBoxes:
        """Boxes from centres (N, 3), dims (N, 3) and local-to-world rotations R (N, 3, 3)."""
        rotation = as_array(R, "R", (None, 3, 3))
        if not is_rotation(rotation):
            raise InputError("R must hold rotation matrices (orthonormal, determinant +1)")
        return cls(center, dims, matrix_to_quat(rotation))

    @property
    def rotation(self) -> np.ndarray:
        """(N, 3, 3) rotations, box-local to world."""
        return quat_to_matrix(self.quat_wxyz)

    def __len__(self) -> int:
        return self.center.shape[0]

    def __getitem__(self, key: int | slice | np.ndarray) -> OrientedBoxes:
        """The boxes picked by an int, slice, index array or boolean mask, still (N, ...)."""
        picked = np.atleast_1d(np.arange(len(self))[key])
        return OrientedBoxes(self.center[picked], self.dims[picked], self.quat_wxyz[picked])

    def _to_world(self, unit_local: np.ndarray) -> np.ndarray:
        """World points (N, *S, 3) of points (*S, 3) given in unit-cube box coordinates."""
        local = unit_local[None] * self.dims.reshape(len(self), *[1] * (unit_local.ndim - 1), 3)
        flat = local.reshape(len(self), unit_local[..., 0].size, 3)
        world = np.einsum("nij,nkj->nki", self.rotation, flat) + self.center[:, None]
        return world.reshape(local.shape)

    def corners(self) -> np.ndarray:
        """World corners (N, 8, 3).

        Bit k of corner index i is its side on local axis k (0 negative, 1 positive):
        0 = (-x, -y, -z), 1 = (+x, -y, -z), 2 = (-x, +y, -z), 3 = (+x, +y, -z),
        4 = (-x, -y, +z), ..., 7 = (+x, +y, +z).
        """
        return self._to_world(0.5 * _CORNER_SIGNS)

    def face_centers(self) -> np.ndarray:
        """World face centres (N, 6, 3), FACES order."""
        return self._to_world(0.5 * _FACE_SIGNS)

    def face_normals(self) -> np.ndarray:
        """Outward unit normals (N, 6, 3), world frame, FACES order."""
        return np.einsum("nij,fj->nfi", self.rotation, _FACE_SIGNS)

    def face_corners(self) -> np.ndarray:
        """World corners (N, 6, 4, 3) of each face, FACES order; on each face they run
        (-,-), (+,-), (+,+), (-,+) over its two tangent axes (lower local index first)."""
        return self._to_world(_FACE_CORNERS)

    def face_grid(self, n: int = 8) -> np.ndarray:
        """World sample points (N, 6, n*n, 3): cell centres of an n x n grid on each face.

        On each face the grid runs over the other two local axes in increasing order (for
        front: y, then z); point i * n + j is cell i along the first, j along the second.
        """
        if not isinstance(n, int | np.integer) or n < 1:
            raise InputError(f"face grid size must be a positive integer, got {n!r}")
        return self._to_world(unit_face_grid(int(n)))

    def to_local(self, points_world: np.ndarray) -> np.ndarray:
        """points_world (M, 3) in each box's local frame, centre at the origin: (N, M, 3)."""
        p = as_array(points_world, "points_world", (None, 3))
        return np.einsum("nji,nmj->nmi", self.rotation, p[None] - self.center[:, None])

    def contains(self, points_world: np.ndarray) -> np.ndarray:
        """(N, M) whether each of points_world (M, 3) lies in each box, surface included."""
        half = 0.5 * self.dims[:, None]
        return (np.abs(self.to_local(points_world)) <= half).all(axis=-1)
