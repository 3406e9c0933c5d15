"""Automatic boxes: PCA oriented boxes and their heading (gravity: `wildlift.geometry.gravity`).

Frames: "world" is the reconstruction's; cameras are OpenCV (x right, y down, z forward).
Box-local axes follow docs/architecture.md §6.3: x is the length (heading, front), y the
width (left), z the height (up); a box's rotation maps box-local to world.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from wildlift.errors import InputError
from wildlift.geometry.checks import as_array, unit
from wildlift.geometry.rotations import is_rotation, matrix_to_quat, quat_to_matrix
from wildlift.rt.lift import LiftConfig, ground_heights, lift
from wildlift.rt.types import Reconstruction

# Rayleigh median / scale: the median norm of a 2D isotropic Gaussian of unit variance.
_RAYLEIGH_MEDIAN = float(np.sqrt(2 * np.log(2)))


def _read_only(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)  # field-wise == on arrays has no single truth value
class Box:
    """One oriented box in the world frame. Arrays are float64 copies, read-only."""

    center: np.ndarray
    """(3,) box centre, world frame."""
    dims: np.ndarray
    """(3,) (length, width, height) along box-local x, y, z; all > 0."""
    rotation: np.ndarray
    """(3, 3) box-local to world, right-handed: columns are local x (length), y (width),
    z (height) in world coordinates."""

    def __post_init__(self) -> None:
        center = as_array(self.center, "center", (3,))
        dims = as_array(self.dims, "dims", (3,))
        rotation = as_array(self.rotation, "rotation", (3, 3))
        if (dims <= 0).any():
            raise InputError(f"dims must be > 0, got {dims.tolist()}")
        if not is_rotation(rotation):
            raise InputError("rotation must be a rotation matrix (orthonormal, determinant +1)")
        object.__setattr__(self, "center", _read_only(center))
        object.__setattr__(self, "dims", _read_only(dims))
        object.__setattr__(self, "rotation", _read_only(rotation))

    @classmethod
    def from_quat(cls, center: np.ndarray, dims: np.ndarray, quat_wxyz: np.ndarray) -> Box:
        """The box of centre (3,), dims (3,) and a local-to-world quaternion (4,) wxyz."""
        return cls(center, dims, quat_to_matrix(as_array(quat_wxyz, "quat_wxyz", (4,))))

    @property
    def quat_wxyz(self) -> np.ndarray:
        """(4,) unit quaternion wxyz of `rotation`, w >= 0."""
        return matrix_to_quat(self.rotation)

    @property
    def up(self) -> np.ndarray:
        """(3,) the box's local z (height) axis in the world."""
        return self.rotation[:, 2]

    @property
    def base_center(self) -> np.ndarray:
        """(3,) world centre of the bottom face: where the box stands on the ground."""
        return self.center - 0.5 * self.dims[2] * self.up


def fit_obb(points_world: np.ndarray, up_world: np.ndarray | None = None, *,
            trim: float = 0.02, vertical: Literal["gravity", "eigenvector"] = "gravity") -> Box:
    """The PCA oriented box of a cluster ``points_world (N, 3)``, N >= 4.

    Axes come from the eigenvectors of the points' covariance:

    - without ``up_world``: unconstrained PCA, largest variance = length (x), smallest =
      height (z), y = z x x. Signs are PCA's (arbitrary); see `propose_heading`.
    - with ``up_world (3,)`` (`up_world` of the frame): the eigenvector most aligned with
      it (largest |dot|) is the one PCA would call vertical and is set aside; the larger
      of the other two, projected on the plane perpendicular to the vertical and
      normalised, is the length, and width = up x length (right-handed). With
      ``vertical="gravity"`` (default) the box's z is ``up_world`` itself; with
      ``"eigenvector"`` it is that eigenvector, signed to point up (the paper's literal
      rule). Gravity is the default because animals' necks and heads tilt the
      covariance: on the simulated body plans the most-vertical eigenvector is 6-12
      degrees off the true up for rhino, elephant and zebra and 40 for a giraffe.

    Extents along each axis run from the ``trim`` to the ``1 - trim`` quantile of the
    points (trim in [0, 0.5)): the cluster's filter leaves a few flying pixels, and 2 %
    on each side ignores them while costing a surface-sampled box almost nothing (its
    faces hold far more than 2 % of the points). The centre is the middle of those
    extents. InputError for fewer than 4 points, coincident or collinear points (no
    orientation) or points with no thickness along a box axis.
    """
    points = as_array(points_world, "points_world", (None, 3))
    if len(points) < 4:
        raise InputError(f"a box needs at least 4 points, got {len(points)}")
    if not 0 <= trim < 0.5:
        raise InputError(f"trim must be in [0, 0.5), got {trim}")
    if vertical not in ("gravity", "eigenvector"):
        raise InputError(f"vertical must be 'gravity' or 'eigenvector', got {vertical!r}")
    mean = points.mean(axis=0)
    centered = points - mean
    variances, eigvecs = np.linalg.eigh(centered.T @ centered / len(points))  # ascending
    if variances[1] <= 1e-12 * variances[2]:
        raise InputError("points_world are coincident or collinear: no box orientation")
    if up_world is None:
        length, height = eigvecs[:, 2], eigvecs[:, 0]
    else:
        up = unit(as_array(up_world, "up_world", (3,)), "up_world")
        along_up = eigvecs.T @ up
        k = int(np.argmax(np.abs(along_up)))
        height = up if vertical == "gravity" else eigvecs[:, k] * np.sign(along_up[k])
        # Larger variance of the other two; eigh sorts ascending.
        major = eigvecs[:, max(j for j in range(3) if j != k)]
        # Never near-parallel to the vertical: the set-aside axis took the largest |dot|.
        length = unit(major - (major @ height) * height, "length axis")
    rotation = np.column_stack([length, np.cross(height, length), height])
    local = centered @ rotation
    low, high = np.quantile(local, [trim, 1 - trim], axis=0)
    dims = high - low
    if (dims <= 1e-9 * dims.max()).any():
        raise InputError(f"points_world have no thickness along a box axis: dims {dims.tolist()}")
    return Box(mean + rotation @ ((low + high) / 2), dims, rotation)


def apply_heading(rotation: np.ndarray, sign: int | np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) with the heading flipped where ``sign`` (...) is -1.

    A flip turns the box 180 degrees about its own up axis (x -> -x, y -> -y, z kept),
    so it stays right-handed and keeps its centre, dims and up.
    """
    R = as_array(rotation, "rotation", (..., 3, 3))
    s = as_array(sign, "sign", (...,))
    if not np.isin(s, (-1, 1)).all():
        raise InputError("sign must be +1 or -1")
    ones = np.ones_like(s)
    return R * np.stack([s, s, ones], axis=-1)[..., None, :]


def propose_heading(centers_world: np.ndarray, length_axes_world: np.ndarray,
                    up_world: np.ndarray, *, frames: np.ndarray | None = None,
                    half_window: int = 3, snr: float = 4.0, min_speed: float = 0.0,
                    link_weight: float = 3.0, prior: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Resolve PCA's 180-degree heading ambiguity along one track.

    ``centers_world (F, 3)`` and ``length_axes_world (F, 3)`` (each frame's box x axis)
    are the track's boxes in time order; ``up_world`` is (F, 3) or (3,); ``frames (F,)``
    strictly increasing frame numbers (default 0..F-1; velocities are per frame).
    Returns ``signs (F,)`` in {+1, -1}, to multiply each length axis by (`apply_heading`),
    and ``confidence (F,)`` in [0, 1].

    The rule: each frame's sign minimises, over the whole track, the disagreement with
    two kinds of evidence, solved exactly by dynamic programming on the chain of frames.

    - Motion (per frame): the velocity is the centre's central difference over
      +-``half_window`` frames, projected on the horizontal plane (perpendicular to up).
      Its weight is 0 up to a signal-to-noise ratio of ``snr`` and 1 from 2 x ``snr``
      (linear between; noise alone exceeds 4 with probability e^-8), times |cos| of the
      angle between the horizontal length axis and the velocity; speeds at or below
      ``min_speed`` (world units per frame) weigh 0.
      The noise is the track's own jitter: the median norm of the horizontal second
      differences of the centres (sqrt(6) sigma Rayleigh for white noise of sigma per
      coordinate), propagated through the difference. Disagreeing costs the weight.
    - Continuity (per consecutive pair): flipped axes should keep pointing the same way;
      the pair costs ``link_weight`` x how anti-parallel the two signed horizontal
      length axes are (0 when they agree), so headings propagate from moving frames
      through slow or stationary ones along the minimal rotation between frames, and a
      link across a PCA length/width swap (near-perpendicular axes) costs almost nothing
      to break.
    - ``prior (F,)``, optional: other evidence per frame, in units of one fully weighted
      motion frame, > 0 where the axis already points forwards (the body's shape,
      `wildlift.annotate.priors.head_evidence`); it adds to the motion's.

    Confidence is 1 - exp(-margin), where the margin is how much more the best labelling
    with the frame's sign flipped costs (its min-marginal gap, in units of one fully
    weighted motion frame): no motion evidence gives 0, and a stationary frame inherits
    its neighbours' confidence only through strong links. Without any evidence the signs
    only make the track's headings consistent with each other.
    """
    centers = as_array(centers_world, "centers_world", (None, 3))
    n = len(centers)
    if n == 0:
        raise InputError("propose_heading needs at least one frame")
    axes = unit(as_array(length_axes_world, "length_axes_world", (n, 3)),
                 "length_axes_world")
    up = unit(np.broadcast_to(as_array(up_world, "up_world", (..., 3)), (n, 3)), "up_world")
    t = np.arange(n, dtype=float) if frames is None else as_array(frames, "frames", (n,))
    if (np.diff(t) <= 0).any():
        raise InputError("frames must be strictly increasing")
    if half_window < 1 or snr <= 0 or min_speed < 0 or link_weight < 0:
        raise InputError("need half_window >= 1, snr > 0, min_speed >= 0, link_weight >= 0")

    def horizontal(v: np.ndarray, up_rows: np.ndarray) -> np.ndarray:
        return v - np.sum(v * up_rows, axis=-1, keepdims=True) * up_rows

    h = horizontal(axes, up)
    index = np.arange(n)
    lo, hi = np.maximum(index - half_window, 0), np.minimum(index + half_window, n - 1)
    span = t[hi] - t[lo]  # 0 only for a single frame
    velocity = horizontal(centers[hi] - centers[lo], up) / np.where(span > 0, span, 1)[:, None]
    speed = np.linalg.norm(velocity, axis=1)
    if n >= 3:
        second = horizontal(centers[2:] - 2 * centers[1:-1] + centers[:-2], up[1:-1])
        sigma = np.median(np.linalg.norm(second, axis=1)) / (np.sqrt(6) * _RAYLEIGH_MEDIAN)
    else:
        sigma = 0.0  # no estimate: only min_speed gates the motion
    # The difference of two positions over `span` frames has sigma sqrt(2) / span noise.
    speed_noise = sigma * np.sqrt(2) / np.where(span > 0, span, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(speed > 0, speed / speed_noise, 0.0)
    moving = np.clip(ratio / snr - 1, 0, 1) * (speed > min_speed)
    along = np.sum(h * velocity, axis=1) / np.where(speed > 0, speed, 1)
    evidence = moving * along  # > 0: PCA's sign already points forwards
    if prior is not None:
        evidence = evidence + as_array(prior, "prior", (n,))
    evidence = evidence.tolist()
    links = (link_weight * np.sum(h[:-1] * h[1:], axis=1)).tolist()  # < 0: PCA flipped

    # Min-sum over states (+1, -1) on the chain; plain floats: 2 states need no arrays.
    def unary(e: float) -> tuple[float, float]:
        return max(0.0, -e), max(0.0, e)

    def step(cost: tuple[float, float], link: float) -> tuple[float, float]:
        # Cost of each next state: stay (sign kept) pays max(0, -link), switch max(0, link).
        keep, switch = max(0.0, -link), max(0.0, link)
        return (min(cost[0] + keep, cost[1] + switch), min(cost[0] + switch, cost[1] + keep))

    forward = [unary(evidence[0])]
    for i in range(1, n):
        moved = step(forward[-1], links[i - 1])
        u = unary(evidence[i])
        forward.append((moved[0] + u[0], moved[1] + u[1]))
    backward = [(0.0, 0.0)] * n
    for i in range(n - 2, -1, -1):
        u = unary(evidence[i + 1])
        nxt = (backward[i + 1][0] + u[0], backward[i + 1][1] + u[1])
        backward[i] = step(nxt, links[i])  # the pair cost is symmetric
    states = [0 if forward[-1][0] <= forward[-1][1] else 1]
    for i in range(n - 2, -1, -1):
        keep, switch = max(0.0, -links[i]), max(0.0, links[i])
        later = states[-1]
        via = [forward[i][s] + (keep if s == later else switch) for s in (0, 1)]
        states.append(0 if via[0] <= via[1] else 1)
    signs = np.where(np.array(states[::-1]) == 0, 1, -1)
    marginal = np.array(forward) + np.array(backward)  # (F, 2)
    confidence = 1 - np.exp(-np.abs(marginal[:, 0] - marginal[:, 1]))
    return signs, confidence


@dataclass(frozen=True, eq=False)
class ClusterFit:
    """One tracked detection lifted to its cluster and boxed (`fit_clusters`)."""

    frame: int
    det_id: int
    track_id: int
    points_world: np.ndarray
    """(N, 3) the cluster's points after the lift's filter."""
    n_points: int
    up: np.ndarray | None
    """(3,) the frame's world up from the gimbal, None without it."""
    box: Box | None
    """PCA's box with its own heading signs; None where `fit_obb` refused the cluster."""
    eye: np.ndarray
    """(3,) the camera centre of the frame, world frame."""
    ground: float | None = None
    """The height along ``up`` of the ground around the mask (`ground_heights`); None
    without ``up`` or ground points."""


def fit_clusters(frames: Iterable[tuple[Reconstruction, np.ndarray | None,
                                        Sequence[Mapping[str, Any]]]],
                 lift_config: LiftConfig, *, size: Sequence[int], trim: float = 0.02,
                 boxes: bool = True, ground: bool = False) -> list[ClusterFit]:
    """The fit's core, shared by `wildlift.annotate.service.fit_video` and the evaluation:
    for each frame's ``(reconstruction, up_world (3,) or None, detections)`` (each
    detection ``{frame, det_id, track_id, rle}`` with its mask at the video's ``size``
    (height, width)), lift every detection with ``lift_config`` and box its cluster with
    `fit_obb` (skipped, ``box`` None, with ``boxes=False``: the track fit does not read
    it). With ``ground`` (and an up), each cluster also carries the ground's height
    around its mask (`ground_heights`). Clusters the lift drops, or with fewer than 4
    points, are left out; a cluster `fit_obb` refuses comes back with ``box`` None."""
    out = []
    for recon, up, dets in frames:
        masks = [{"size": list(size), "counts": d["rle"]} for d in dets]
        clusters = lift(recon, masks, lift_config)
        grounds = (ground_heights(recon, masks, up) if ground and up is not None and dets
                   else [None] * len(dets))
        for d, cluster, height in zip(dets, clusters, grounds, strict=True):
            if cluster.dropped is not None or cluster.n_points < 4:
                continue
            box: Box | None = None
            if boxes:
                try:
                    box = fit_obb(cluster.points_world, up, trim=trim)
                except InputError:
                    pass
            out.append(ClusterFit(int(d["frame"]), int(d["det_id"]), int(d["track_id"]),
                                  cluster.points_world, int(cluster.n_points), up, box,
                                  np.asarray(recon.cam2world[:3, 3], dtype=float), height))
    return out
