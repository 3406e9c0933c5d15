"""Automatic boxes: the telemetry ground normal, PCA oriented boxes and their heading.

Frames: "world" is the reconstruction's; cameras are OpenCV (x right, y down, z forward).
Box-local axes follow DESIGN §6: x is the length (heading, front), y the width (left),
z the height (up); a box's rotation maps box-local to world.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from wildlift.errors import InputError
from wildlift.geometry.rotations import _as_array, is_rotation, matrix_to_quat, quat_to_matrix

# Rayleigh median / scale: the median norm of a 2D isotropic Gaussian of unit variance.
_RAYLEIGH_MEDIAN = float(np.sqrt(2 * np.log(2)))


def _read_only(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a.flags.writeable = False
    return a


def _unit(v: np.ndarray, name: str) -> np.ndarray:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    if (norm <= 0).any():
        raise InputError(f"{name} has a zero-length vector")
    return v / norm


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
        center = _as_array(self.center, "center", (3,))
        dims = _as_array(self.dims, "dims", (3,))
        rotation = _as_array(self.rotation, "rotation", (3, 3))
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
        return cls(center, dims, quat_to_matrix(_as_array(quat_wxyz, "quat_wxyz", (4,))))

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


def ground_normal_cam(pitch_deg: float | np.ndarray, roll_deg: float | np.ndarray) -> np.ndarray:
    """Gravity ("down") as unit vectors (..., 3) in OpenCV camera axes, from DJI gimbal
    pitch and roll (...) in degrees (pitch positive up, -90 nadir; roll positive right
    side down). Yaw does not enter: it turns about gravity.

    DJI composes yaw, pitch, roll as Z-Y-X (research/telemetry.md §6), which puts gravity
    at [sin r cos p, cos r cos p, -sin p]. The paper's Equation 2,
    [sin r, cos p cos r, -sin p cos r], applies roll first: it is the same vector at
    r = 0 and otherwise off by |r| (1 - cos p) to first order (1.4 degrees at r = 3,
    p = -57). We use the exact composition: it costs nothing and keeps the error budget
    for the reconstruction's own rotations.
    """
    p = np.radians(_as_array(pitch_deg, "pitch_deg", (...,)))
    r = np.radians(_as_array(roll_deg, "roll_deg", (...,)))
    p, r = np.broadcast_arrays(p, r)
    return np.stack([np.sin(r) * np.cos(p), np.cos(r) * np.cos(p), -np.sin(p)], axis=-1)


def up_world(cam2world: np.ndarray, pitch_deg: float | np.ndarray,
             roll_deg: float | np.ndarray) -> np.ndarray:
    """Unit "up" (..., 3) in the reconstruction world: -(R_cam2world @ n_cam).

    ``cam2world (..., 4, 4)`` is the frame's pose; pitch and roll (...) broadcast with it.
    The rotation block is normalised away, so a similarity pose (scaled) also works.
    """
    pose = _as_array(cam2world, "cam2world", (..., 4, 4))
    down_cam = ground_normal_cam(pitch_deg, roll_deg)
    down_world = np.einsum("...ij,...j->...i", pose[..., :3, :3], down_cam)
    return -_unit(down_world, "R_cam2world @ n_cam")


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
    points = _as_array(points_world, "points_world", (None, 3))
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
        up = _unit(_as_array(up_world, "up_world", (3,)), "up_world")
        along_up = eigvecs.T @ up
        k = int(np.argmax(np.abs(along_up)))
        height = up if vertical == "gravity" else eigvecs[:, k] * np.sign(along_up[k])
        # Larger variance of the other two; eigh sorts ascending.
        major = eigvecs[:, max(j for j in range(3) if j != k)]
        # Never near-parallel to the vertical: the set-aside axis took the largest |dot|.
        length = _unit(major - (major @ height) * height, "length axis")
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
    R = _as_array(rotation, "rotation", (..., 3, 3))
    s = _as_array(sign, "sign", (...,))
    if not np.isin(s, (-1, 1)).all():
        raise InputError("sign must be +1 or -1")
    ones = np.ones_like(s)
    return R * np.stack([s, s, ones], axis=-1)[..., None, :]


def propose_heading(centers_world: np.ndarray, length_axes_world: np.ndarray,
                    up_world: np.ndarray, *, frames: np.ndarray | None = None,
                    half_window: int = 3, snr: float = 4.0, min_speed: float = 0.0,
                    link_weight: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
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

    Confidence is 1 - exp(-margin), where the margin is how much more the best labelling
    with the frame's sign flipped costs (its min-marginal gap, in units of one fully
    weighted motion frame): no motion evidence gives 0, and a stationary frame inherits
    its neighbours' confidence only through strong links. Without any evidence the signs
    only make the track's headings consistent with each other.
    """
    centers = _as_array(centers_world, "centers_world", (None, 3))
    n = len(centers)
    if n == 0:
        raise InputError("propose_heading needs at least one frame")
    axes = _unit(_as_array(length_axes_world, "length_axes_world", (n, 3)),
                 "length_axes_world")
    up = _unit(np.broadcast_to(_as_array(up_world, "up_world", (..., 3)), (n, 3)), "up_world")
    t = np.arange(n, dtype=float) if frames is None else _as_array(frames, "frames", (n,))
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
    evidence = (moving * along).tolist()  # > 0: PCA's sign already points forwards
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
