"""Face occlusion between oriented boxes by ray casting (WildLIFT-V).

For each tested face of box i, segments run from the eye to the cell centres of an n x n grid
on the face (`OrientedBoxes.face_grid`). A sample is occluded when its segment passes through
the interior of another box j before reaching it; the segments are tested against every box
with the slab method (Kay & Kajiya 1986). A face's O_f is the percentage of its samples
occluded.

Each box is handled in its own *unit frame*: box-local coordinates divided by the half
dimensions, u = diag(2 / dims) R^T (p - c), in which the box is the cube |u|_inf <= 1. A
segment p(t) = a + t (b - a) maps to u(t) = u_a + t (u_b - u_a) with the same parameter t,
so the slab intervals are found there with no per-axis half sizes. Parameters t are
fractions of the segment, hence unit-free: one tolerance serves every scale.

`face_occlusion` first drops (face, box) pairs that cannot meet (bounding spheres against
the sight line to the face centre, a conservative test), so a spread-out herd costs far less
than the full K faces x M boxes x n*n samples.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from wildlift.errors import InputError
from wildlift.geometry.boxes import FACE_AXES, FACES, OrientedBoxes, unit_face_grid
from wildlift.geometry.checks import as_array

EPS = 1e-9
"""Tolerance on the segment parameter t (a fraction of the eye-to-sample distance).

A segment only counts as blocked by box j when it is inside j over some t in
(EPS, 1 - EPS): a sample lying on j's surface (touching or flush boxes) is not occluded by
j, while an eye inside j blocks everything outside j.
"""


@dataclass(frozen=True, eq=False)  # field-wise == on arrays has no single truth value
class FaceOcclusion:
    """Occlusion of each face of N boxes, FACES order; n*n samples per face."""

    pct: np.ndarray
    """(N, 6) float: percent of the face's samples occluded by another box; NaN where the
    face was not tested."""
    occluder: np.ndarray
    """(N, 6) int: index into the boxes of the box blocking most of the face's samples (ties:
    the lower index); -1 where nothing blocks it or the face was not tested."""
    blocked: np.ndarray
    """(N, 6, n*n) bool: which samples (`face_grid` order) are occluded; False where the
    face was not tested."""


def _check_boxes(boxes: object) -> OrientedBoxes:
    if not isinstance(boxes, OrientedBoxes):
        raise InputError(f"boxes must be OrientedBoxes, got {type(boxes).__name__}")
    return boxes


# Each face's outward normal as (local axis, sign), FACES order.
_AXIS = np.array([FACE_AXES[f][0] for f in FACES])
_SIGN = np.array([FACE_AXES[f][1] for f in FACES], dtype=float)


@lru_cache(maxsize=16)
def _unit_grid(n: int) -> np.ndarray:
    """`face_grid`'s samples (6, n*n, 3) on the unit cube [-1/2, 1/2]^3, cached, read-only."""
    grid = unit_face_grid(n)
    grid.flags.writeable = False
    return grid


def _unit_frames(rotation: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """(M, 3, 3) matrices A = diag(2 / dims) R^T mapping world offsets to unit-frame ones."""
    # Row k of R^T is local axis k in world; scaling it by 2 / dims[k] makes the half size 1.
    return rotation.transpose(0, 2, 1) * (2.0 / dims)[:, :, None]


def _facing(eye: np.ndarray, boxes: OrientedBoxes, rotation: np.ndarray) -> np.ndarray:
    # n . (eye - face centre) = sign * e_a - dims_a / 2 for the eye e in box-local axes:
    # one (N, 3) transform instead of the world normals and centres of all 6N faces.
    local = np.einsum("nji,nj->ni", rotation, eye - boxes.center)
    return _SIGN * local[:, _AXIS] > 0.5 * boxes.dims[:, _AXIS]


def _axis_interval(origin: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameters (lo, hi) where the lines origin + t delta cross the slab |u| <= 1 of one axis.

    |o + t d| <= 1 holds for t in [mid - reach, mid + reach], mid = -o / d, reach = 1 / |d|.
    A zero (or subnormal) d makes reach infinite and lo or hi NaN (inf - inf, or mid =
    0 * inf): callers find and redo those entries, so the warnings are silenced here.
    """
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        mid = np.divide(1.0, delta)
        reach = np.abs(mid)
        np.multiply(mid, -origin, out=mid)  # in place: fewer large temporaries
        hi = np.add(mid, reach)
        lo = np.subtract(mid, reach, out=reach)
    return lo, hi


def _slab(origin_u: list[np.ndarray], delta_u: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Line parameters (t_enter, t_exit), each (M, R), of the lines u(t) = origin + t delta
    through the cube |u|_inf <= 1, given per unit-frame axis: origin_u[k] (M, R) or (M, 1),
    delta_u[k] (M, R). A missed cube gives t_enter = +inf, t_exit = -inf or t_enter > t_exit.

    One (M, R) block per axis rather than a (3, M, R) stack keeps every temporary small,
    so numpy reuses freed memory instead of mapping (and faulting in) fresh pages per call:
    at 7 boxes x 2240 rays that halves the time.
    """
    t_enter, t_exit = _axis_interval(origin_u[0], delta_u[0])
    for k in (1, 2):
        lo, hi = _axis_interval(origin_u[k], delta_u[k])
        # np.maximum / np.minimum propagate NaN, so a slab parallel to its line shows below.
        np.maximum(t_enter, lo, out=t_enter)
        np.minimum(t_exit, hi, out=t_exit)
    redo = np.isnan(t_enter) | np.isnan(t_exit)
    if redo.any():
        # Rare: lines parallel to a slab. Such a line is inside that slab for every t or for
        # none, by where it starts (surface included); redo just those entries.
        m, r = np.nonzero(redo)
        shape = delta_u[0].shape
        o = np.stack([np.broadcast_to(axis, shape)[m, r] for axis in origin_u])  # (3, B)
        d = np.stack([axis[m, r] for axis in delta_u])
        lo, hi = _axis_interval(o, d)
        with np.errstate(divide="ignore", over="ignore"):
            parallel = np.isinf(np.divide(1.0, d))  # the entries where reach was infinite
        inside = np.abs(o) <= 1.0
        lo = np.where(parallel, np.where(inside, -np.inf, np.inf), lo)
        hi = np.where(parallel, np.where(inside, np.inf, -np.inf), hi)
        t_enter[m, r] = lo.max(axis=0)
        t_exit[m, r] = hi.min(axis=0)
    return t_enter, t_exit


def ray_box_entry(
    origins: np.ndarray, targets: np.ndarray, boxes: OrientedBoxes
) -> tuple[np.ndarray, np.ndarray]:
    """Where the lines origin + t (target - origin) cross each box (slab method).

    origins, targets: (R, 3) world points. Returns (t_enter, t_exit), each (R, M) for the M
    boxes: the line is inside box m (surface included) exactly for t in [t_enter, t_exit],
    so segment r meets box m iff t_enter <= t_exit, t_enter <= 1 and t_exit >= 0. The
    parameters are not clipped to [0, 1]. A missed box gives t_enter = +inf and
    t_exit = -inf (a line parallel to a slab, outside it) or t_enter > t_exit. A line
    parallel to a slab is inside it when its origin is (surface included); an origin equal
    to its target is a point, in the box (-inf, +inf) or not (+inf, -inf). No floating-point
    warnings escape.
    """
    o = as_array(origins, "origins", (None, 3))
    b = as_array(targets, "targets", (o.shape[0], 3))
    boxes = _check_boxes(boxes)
    r, m = o.shape[0], len(boxes)
    if r == 0 or m == 0:
        return np.full((r, m), np.inf), np.full((r, m), -np.inf)
    frames = _unit_frames(boxes.rotation, boxes.dims)
    # Unit frames: u = A (p - c). Row k of every A maps all R points at once: (M, 3) @ (3, R).
    o_rel = [
        frames[:, k] @ o.T - (frames[:, k] * boxes.center).sum(axis=1)[:, None] for k in range(3)
    ]
    delta = [frames[:, k] @ (b - o).T for k in range(3)]
    t_enter, t_exit = _slab(o_rel, delta)
    return np.ascontiguousarray(t_enter.T), np.ascontiguousarray(t_exit.T)


def _check_grid_size(n: object) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise InputError(f"face grid size n must be a positive integer, got {n!r}")
    return int(n)


def _check_test(test: object, count: int) -> np.ndarray:
    arr = np.asarray(test)
    if arr.dtype != bool:
        raise InputError(f"test must be a boolean array, got dtype {arr.dtype}")
    if arr.shape != (count, len(FACES)):
        raise InputError(f"test must have shape ({count}, {len(FACES)}), got {arr.shape}")
    return arr


def _candidates(
    eye: np.ndarray,
    boxes: OrientedBoxes,
    rotation: np.ndarray,
    owner: np.ndarray,
    face: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(face, box) pairs (P,) each, indices into the K tested faces and the M boxes, whose
    segments may meet: box m != the face's owner and m's bounding sphere within reach of
    the sight line eye -> face centre.

    A broad phase, and a conservative one: a point eye + t (s - eye) on the segment to any
    sample s of the face lies within t |s - centre| <= r_face of the point eye + t
    (centre - eye), so a box whose sphere (centre c_m, radius r_m) meets such a segment
    lies within r_m + r_face of the segment eye -> centre. Typical herds leave a small share
    of the K x M pairs for the slab test.
    """
    dims = boxes.dims
    # Face centre: R_i (sign * dims_i[a] / 2 along local axis a) + c_i.
    half_normal = (
        rotation[owner, :, _AXIS[face]] * (0.5 * _SIGN[face] * dims[owner, _AXIS[face]])[:, None]
    )
    sight = half_normal + boxes.center[owner] - eye  # (K, 3) eye -> face centre
    # Face half-diagonal from its two in-face sides: |dims|^2 minus the normal side squared.
    face_radius = 0.5 * np.sqrt((dims[owner] ** 2).sum(axis=1) - dims[owner, _AXIS[face]] ** 2)
    box_radius = 0.5 * np.linalg.norm(dims, axis=1)  # (M,)
    to_box = boxes.center - eye  # (M, 3)
    length2 = np.maximum((sight**2).sum(axis=1), np.finfo(float).tiny)
    t = np.clip(sight @ to_box.T / length2[:, None], 0.0, 1.0)  # (K, M) closest point
    gap = np.linalg.norm(to_box[None] - t[..., None] * sight[:, None], axis=2)
    # A relative margin covers rounding in the distances; it only keeps extra pairs.
    scale = np.sqrt(length2)[:, None] + np.linalg.norm(to_box, axis=1)
    reach = face_radius[:, None] + box_radius + 1e-9 * scale
    near = gap <= reach
    near[np.arange(owner.size), owner] = False  # box i never hides its own faces
    return np.nonzero(near)


def facing(eye_world: np.ndarray, boxes: OrientedBoxes) -> np.ndarray:
    """(N, 6) bool: faces whose outward normal points to the eye, n . (eye - centre) > 0."""
    eye = as_array(eye_world, "eye_world", (3,))
    boxes = _check_boxes(boxes)
    return _facing(eye, boxes, boxes.rotation)


def face_occlusion(
    eye_world: np.ndarray,
    boxes: OrientedBoxes,
    test: np.ndarray | None = None,
    n: int = 8,
) -> FaceOcclusion:
    """Percent of each face's n x n samples hidden from the eye by the other boxes.

    eye_world: (3,) camera centre, world frame. boxes: N boxes. test: (N, 6) bool, the faces
    to test (default `facing`: those whose outward normal points to the eye). n: grid size,
    n*n samples per face at `face_grid(n)`'s cell centres.

    Sample s of box i is occluded iff, for some box j != i, the segment eye -> s is inside j
    over some t with EPS < t < 1 - EPS, i.e. max(t_enter, EPS) < min(t_exit, 1 - EPS): box j
    lies between the eye and the sample, or holds the eye. A box never occludes itself, and
    a sample on j's surface reached from outside (touching boxes) is not occluded by j.
    No Python loop over rays or boxes: a broad phase keeps the (tested face, other box)
    pairs whose bounding spheres come near the face's sight line (conservatively), then one
    slab pass covers those pairs x n*n samples.
    """
    eye = as_array(eye_world, "eye_world", (3,))
    boxes = _check_boxes(boxes)
    size = _check_grid_size(n)
    count, nface, per_face = len(boxes), len(FACES), size * size
    rotation = boxes.rotation  # (N, 3, 3), computed once: quaternion conversion is not free
    test = _facing(eye, boxes, rotation) if test is None else _check_test(test, count)

    pct = np.full((count, nface), np.nan)
    occluder = np.full((count, nface), -1, dtype=np.int64)
    blocked = np.zeros((count, nface, per_face), dtype=bool)
    tested = np.flatnonzero(test)  # K flat indices i * 6 + f of the tested faces
    if count < 2 or tested.size == 0:
        pct.reshape(-1)[tested] = 0.0  # nothing else to hide them
        return FaceOcclusion(pct, occluder, blocked)

    k = tested.size
    owner, face = np.divmod(tested, nface)
    frames = _unit_frames(rotation, boxes.dims)
    pair_face, pair_box = _candidates(eye, boxes, rotation, owner, face)
    hidden = np.zeros((k, count, per_face), dtype=bool)  # (K, M, S): sample s hidden by m
    if pair_face.size:
        # Samples of the tested faces, as `face_grid` places them: R_i (dims_i * g) + c_i.
        local = _unit_grid(size)[face] * boxes.dims[owner, None]  # (K, S, 3)
        rel = local @ rotation[owner].transpose(0, 2, 1) + (boxes.center[owner] - eye)[:, None]
        # Eye-to-sample vectors of each candidate pair in its box's unit frame: (P, S, 3).
        delta_u = rel[pair_face] @ frames[pair_box].transpose(0, 2, 1)
        # Every segment starts at the eye: one unit-frame origin per pair, (P, 1) per axis.
        eye_u = np.einsum("pkj,pj->kp", frames[pair_box], eye - boxes.center[pair_box])
        t_enter, t_exit = _slab(
            [axis[:, None] for axis in eye_u], [delta_u[..., axis] for axis in range(3)]
        )  # (P, S)
        np.maximum(t_enter, EPS, out=t_enter)  # clip the inside interval to (EPS, 1 - EPS)
        np.minimum(t_exit, 1.0 - EPS, out=t_exit)
        hidden[pair_face, pair_box] = t_enter < t_exit

    by_box = np.count_nonzero(hidden, axis=2)  # (K, M) samples of each tested face hidden by m
    face_blocked = hidden.any(axis=1)  # (K, S)
    best = by_box.argmax(axis=1)  # argmax takes the first maximum: ties go to the lower index
    pct.reshape(-1)[tested] = face_blocked.sum(axis=1) * (100.0 / per_face)
    occluder.reshape(-1)[tested] = np.where(by_box.max(axis=1) > 0, best, -1)
    blocked.reshape(-1, per_face)[tested] = face_blocked
    return FaceOcclusion(pct, occluder, blocked)
