"""The track-level box fit: one animal's boxes from all of its frames (docs/fitting.md).

A per-frame PCA box (`wildlift.annotate.fit.fit_obb`) sees only the visible surface of one
frame. Over a track the footage knows more: the animal's size does not change, its
centre and heading move smoothly, and the hidden half of the body lies behind the visible
surface. `fit_track` uses each of these, every one an option of `FitSettings` so that
each can be switched off and measured (EVALUATION.md, the fit's ablation).

Frames follow `wildlift.annotate.fit`: world is the reconstruction's, box-local x is the
length (front), y the width (left), z the height (up).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from wildlift.annotate.fit import Box, ClusterFit, apply_heading, propose_heading
from wildlift.annotate.priors import SIZE_SPREAD, head_evidence, proportions, size_prior
from wildlift.errors import InputError
from wildlift.geometry.checks import as_array, unit


@dataclass(frozen=True, eq=False)
class TrackBox:
    """One fitted box of a track and what the fit knows of it."""

    frame: int
    box: Box
    heading_confidence: float
    """In [0, 1] (`propose_heading`)."""
    inliers: float
    """Share of the frame's points inside the box."""
    n_points: int
    silhouette: float = 1.0
    """In [0, 1]: how well the box's outline seen from the frame's camera agrees with the
    mask's (`silhouette_agreement`)."""

    @property
    def confidence(self) -> float:
        """In [0, 1]: how far the box can be trusted as it is (docs/fitting.md §5): the
        share of the frame's points the box holds, times its silhouette agreement, halved
        where the heading has no evidence. The browser tool's "next frame to check" and
        the simulated annotator visit the lowest first."""
        return float(self.inliers * self.silhouette * (0.5 + 0.5 * self.heading_confidence))


def _horizontal_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    seed = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = unit(seed - (seed @ up) * up, "basis")
    return e1, np.cross(up, e1)


def horizontal_axis(points_world: np.ndarray, up_world: np.ndarray) -> tuple[np.ndarray, float]:
    """The major axis (3,) of ``points_world (N, 3)`` in the plane normal to ``up_world``,
    and the elongation 1 - minor / major variance there, in [0, 1]."""
    points = as_array(points_world, "points_world", (None, 3))
    up = unit(as_array(up_world, "up_world", (3,)), "up_world")
    e1, e2 = _horizontal_basis(up)
    xy = (points - points.mean(axis=0)) @ np.column_stack([e1, e2])
    variances, vectors = np.linalg.eigh(xy.T @ xy / max(len(points), 1))
    major = vectors[:, 1]
    elongation = 1.0 - variances[0] / variances[1] if variances[1] > 0 else 0.0
    return unit(major[0] * e1 + major[1] * e2, "major axis"), float(np.clip(elongation, 0, 1))


def rts_smooth(t: np.ndarray, z: np.ndarray, r: np.ndarray, q: float) -> np.ndarray:
    """Rauch-Tung-Striebel smoothing of observations ``z (F, D)`` at strictly increasing
    times ``t (F,)`` with a constant-velocity model per coordinate: observation variance
    ``r (F,)`` (> 0) and white acceleration of spectral density ``q`` (> 0). Returns the
    smoothed positions (F, D)."""
    t = as_array(t, "t", (None,))
    n = len(t)
    z = as_array(z, "z", (n, None))
    r = as_array(r, "r", (n,))
    if n and (np.diff(t) <= 0).any():
        raise InputError("t must be strictly increasing")
    if not q > 0 or (r <= 0).any():
        raise InputError("need q > 0 and r > 0")
    if n == 0:
        return z.copy()
    d = z.shape[1]
    H = np.array([1.0, 0.0])
    filtered = np.zeros((n, 2, d))  # (position, velocity) per coordinate
    filtered_P = np.zeros((n, 2, 2))  # one covariance serves every coordinate
    predicted = np.zeros((n, 2, d))
    predicted_P = np.zeros((n, 2, 2))
    x = np.stack([z[0], np.zeros(d)])
    P = np.diag([r[0], 1e6 * r[0] + 1.0])
    for i in range(n):
        if i > 0:
            dt = t[i] - t[i - 1]
            F = np.array([[1.0, dt], [0.0, 1.0]])
            x = F @ x
            P = F @ P @ F.T + q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        predicted[i], predicted_P[i] = x, P
        gain = P @ H / (H @ P @ H + r[i])
        x = x + np.outer(gain, z[i] - x[0])
        P = P - np.outer(gain, H @ P)
        filtered[i], filtered_P[i] = x, P
    out = filtered.copy()
    for i in range(n - 2, -1, -1):
        F = np.array([[1.0, t[i + 1] - t[i]], [0.0, 1.0]])
        C = filtered_P[i] @ F.T @ np.linalg.inv(predicted_P[i + 1])
        out[i] = filtered[i] + C @ (out[i + 1] - predicted[i + 1])
    return out[:, 0, :]


def _jitter(z: np.ndarray) -> float:
    """Per-frame noise (std per coordinate) of positions ``z (F, D)`` from the median norm
    of their second differences (white noise of sigma gives sqrt(6) sigma per coordinate)."""
    if len(z) < 3:
        return 0.0
    second = z[2:] - 2 * z[1:-1] + z[:-2]
    return float(np.median(np.linalg.norm(second, axis=1)) / (np.sqrt(6) * np.sqrt(z.shape[1])))


N_DIRECTIONS = 12
"""Directions across the view along which a silhouette's extent is measured."""
YAW_BINS = 90
"""Yaw hypotheses over 180 degrees (2 degrees apart)."""


@dataclass(frozen=True)
class FitSettings:
    """The options of the fit, recorded in each `FittingRan` (``settings["fit"]``).

    The defaults are the ones the ablation on held-out flights supports (EVALUATION.md).
    """

    yaw_from: str = "points"
    """"points": the horizontal PCA axis of each frame's points, weighted by how elongated
    they are; "silhouette": the yaw whose box of the track's size best explains each
    frame's outline (docs/fitting.md §1; measured worse: the bodies are not boxes)."""
    smooth_yaw: bool = True
    """Choose the whole track's yaws at once (dynamic programming over `YAW_BINS`, a turn
    of ``turn_deg`` in one frame costing one unit of the typical misfit); off: each
    frame's best yaw alone."""
    turn_deg: float = 3.0
    """The turn per frame that costs as much as one unit of the typical misfit."""
    track_dims: bool = True
    """One length, width and height per track, each the weighted median of its frames'
    extents where that axis lies across the view; off: each frame's own extents."""
    shape_prior: bool = True
    """Pull the track's size towards its species' proportions (`priors`) where its views
    show an axis little; needs the track's class."""
    size_prior: bool = False
    """Also pull the track's overall size towards its species' size in metres, where the
    video's scale is known (docs/fitting.md §2)."""
    amodal: bool = True
    """Place the centre behind the near surface by the body's half-depth along the view;
    off: in the middle of the visible points' distances, as a box fitted to them has it."""
    range_quantile: float = 0.1
    """The quantile of a cluster's distances from the camera taken as its near surface:
    the smear at a mask's edges only adds points behind the animal."""
    ground_range: float = 0.0
    """Weight in [0, 1] of the ground's evidence for the centre's distance (§3): the
    distance along the sight line at which the box's base meets the ground around the
    mask (the same frame's depth); 0: the near surface alone."""
    steady_motion: bool = True
    """The heading reads the centres with their distances smoothed over the track (§4);
    off: the centres as fitted."""
    head_weight: float = 1.0
    """Weight per frame, in units of one fully weighted moving frame, of the body's shape
    as evidence of which end is the head (`priors.HEAD_CUES`: the giraffe's raised neck,
    the head reaching beyond the torso); 0: the motion and continuity alone (§4)."""
    head_across: float = 0.25
    """Each frame's head cue is weighted by (1 - (ray . length)^2) to this power: measured
    along a length that points at the camera, it reads the depth's error, not the body;
    0: every frame at full weight."""
    motion_window: int = 3
    """Half-window (frames) of the velocity the heading reads (`propose_heading`)."""
    smoothing: float = 0.01
    """Process noise of the distance smoother the heading reads, as a share of the
    distances' jitter (smaller: smoother)."""
    trim: float = 0.005
    """Quantile trimmed at each end of an extent (an extent is reached at a corner, so a
    large trim cuts it)."""

    def __post_init__(self) -> None:
        if not 0 < self.range_quantile < 1:
            raise InputError(f"range_quantile must be in (0, 1), got {self.range_quantile}")
        if self.yaw_from not in ("silhouette", "points"):
            raise InputError(f"yaw_from must be 'silhouette' or 'points', got {self.yaw_from!r}")
        if not self.turn_deg > 0:
            raise InputError(f"turn_deg must be > 0, got {self.turn_deg}")
        if not 0 <= self.ground_range <= 1:
            raise InputError(f"ground_range must be in [0, 1], got {self.ground_range}")
        if not self.head_weight >= 0:
            raise InputError(f"head_weight must be >= 0, got {self.head_weight}")
        if not self.head_across >= 0:
            raise InputError(f"head_across must be >= 0, got {self.head_across}")
        if self.motion_window < 1:
            raise InputError(f"motion_window must be >= 1, got {self.motion_window}")
        if not self.smoothing > 0:
            raise InputError(f"smoothing must be > 0, got {self.smoothing}")
        if not 0 <= self.trim < 0.5:
            raise InputError(f"trim must be in [0, 0.5), got {self.trim}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def parse(cls, options: Sequence[str]) -> FitSettings:
        """Settings from ``NAME=VALUE`` strings (the CLI's ``--option``), each value read
        as its field's type; InputError naming the options for anything else."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        values: dict[str, Any] = {}
        for option in options:
            name, sep, text = option.partition("=")
            name = name.strip().replace("-", "_")
            if not sep or name not in fields:
                raise InputError(f"fit option {option!r}: expected NAME=VALUE with NAME one "
                                 f"of {', '.join(fields)}")
            default = fields[name].default
            try:
                if isinstance(default, bool):
                    if text.strip().lower() not in ("true", "false", "1", "0", "on", "off"):
                        raise ValueError(text)
                    values[name] = text.strip().lower() in ("true", "1", "on")
                else:
                    values[name] = type(default)(text.strip())
            except ValueError:
                raise InputError(f"fit option {name}: {text!r} is not a "
                                 f"{type(default).__name__}") from None
        return cls(**values)


@dataclass(frozen=True, eq=False)
class FrameView:
    """One frame's cluster as its camera sees it (`frame_view`)."""

    ray: np.ndarray
    """(3,) unit direction from the camera centre to the cluster."""
    across: np.ndarray
    """(2, 3) orthonormal basis of the plane across ``ray``."""
    distance: float
    """Median distance of the cluster's points from the camera centre."""
    extents: np.ndarray
    """(N_DIRECTIONS,) the outline's extent along each direction of `directions`, at
    ``distance``, world units."""
    center: np.ndarray
    """(2,) the outline's centre in ``across`` coordinates at ``distance``."""


def directions(n: int = N_DIRECTIONS) -> np.ndarray:
    """(n, 2) unit directions over half a turn, in a `FrameView`'s ``across`` plane."""
    phi = np.arange(n) * np.pi / n
    return np.column_stack([np.cos(phi), np.sin(phi)])


def frame_view(points_world: np.ndarray, eye_world: np.ndarray, *, trim: float = 0.02
               ) -> FrameView:
    """The outline of ``points_world (N, 3)`` seen from ``eye_world (3,)``: every point
    is carried along its own ray to the cluster's median distance (a ray's direction
    comes from the pixel and is exact; its depth is what errs), and the outline is
    measured there by its trimmed extent along `directions`."""
    points = as_array(points_world, "points_world", (None, 3))
    eye = as_array(eye_world, "eye_world", (3,))
    if len(points) < 4:
        raise InputError(f"a frame view needs at least 4 points, got {len(points)}")
    rel = points - eye
    norm = np.linalg.norm(rel, axis=1)
    ray = unit((rel / norm[:, None]).mean(axis=0), "the cluster's mean ray")
    seed = np.array([0.0, 0.0, 1.0]) if abs(ray[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    p1 = unit(np.cross(ray, seed), "basis")
    across = np.stack([p1, np.cross(ray, p1)])
    distance = float(np.median(norm))
    q = distance * (rel @ across.T) / (rel @ ray)[:, None]
    u = directions()
    lo, hi = np.quantile(q @ u.T, [trim, 1 - trim], axis=0)
    center = np.linalg.lstsq(u, (lo + hi) / 2, rcond=None)[0]
    return FrameView(ray, across, distance, hi - lo, center)


def _yaw_axes(up: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Rotations (G, 3, 3) box-local to world for yaws (G,) about ``up`` (3,), measured in
    `_horizontal_basis` of ``up``."""
    e1, e2 = _horizontal_basis(up)
    length = np.cos(yaw)[:, None] * e1 + np.sin(yaw)[:, None] * e2
    width = np.cross(up, length)
    return np.stack([length, width, np.broadcast_to(up, length.shape)], axis=-1)


def outline_model(view: FrameView, rotations: np.ndarray) -> np.ndarray:
    """(G, N_DIRECTIONS, 3): how much each box axis of ``rotations (G, 3, 3)`` adds to the
    outline's extent along each direction per unit of its dimension. A box's silhouette
    under a distant camera is the zonotope of its three projected edges, so its extent
    along u is sum_k dims_k |u . P a_k|."""
    projected = np.einsum("ij,gjk->gik", view.across, rotations)  # (G, 2, 3)
    return np.abs(np.einsum("dj,gjk->gdk", directions(), projected))


def silhouette_agreement(view: FrameView, rotation: np.ndarray, dims: np.ndarray) -> float:
    """In [0, 1]: the mean over `directions` of min / max of the box's outline extent
    (``rotation (3, 3)``, ``dims (3,)``) and the mask's (``view``): 1 where the box's
    outline spans the mask's along every direction across the view."""
    box = outline_model(view, np.asarray(rotation, float)[None])[0] @ np.asarray(dims, float)
    mask = view.extents
    return float(np.mean(np.minimum(box, mask) / np.maximum(np.maximum(box, mask), 1e-12)))


def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """The weighted median of ``values (N,)`` under ``weights (N,)`` >= 0 (the plain median
    when every weight is 0)."""
    values, weights = np.asarray(values, float), np.asarray(weights, float)
    order = np.argsort(values)
    cum = np.cumsum(weights[order])
    if cum[-1] <= 0:
        return float(np.median(values))
    return float(values[order[np.searchsorted(cum, 0.5 * cum[-1])]])


def chain_argmin(unary: np.ndarray, dt: np.ndarray, turn_cost: float) -> np.ndarray:
    """The yaw bin per frame (F,) minimising ``unary (F, G)`` plus, between consecutive
    frames ``dt (F - 1,)`` apart, ``turn_cost`` x (turn in bins, modulo G)^2 / dt: exact
    dynamic programming (Viterbi) over the chain."""
    n, g = unary.shape
    bins = np.arange(g)
    turn = np.abs(bins[:, None] - bins[None, :])
    turn = np.minimum(turn, g - turn).astype(float) ** 2  # yaw is modulo 180 degrees
    cost = unary[0].copy()
    back = np.zeros((n, g), dtype=int)
    for i in range(1, n):
        total = cost[:, None] + turn_cost * turn / dt[i - 1]
        back[i] = np.argmin(total, axis=0)
        cost = total[back[i], bins] + unary[i]
    path = np.empty(n, dtype=int)
    path[-1] = int(np.argmin(cost))
    for i in range(n - 1, 0, -1):
        path[i - 1] = back[i, path[i]]
    return path


def _outline_yaws(views: Sequence[FrameView], rotations: np.ndarray, start: np.ndarray,
                  choose: Any, ratios: np.ndarray | None) -> np.ndarray:
    """The yaw bins (F,) whose box of the track's one size best explains every frame's
    outline, alternating with that size (a least-squares zonotope fit, the species'
    proportions as a prior) three times from the bins ``start``."""
    index = np.arange(len(views))
    models = np.array([outline_model(v, r) for v, r in zip(views, rotations, strict=True)])
    extents = np.array([v.extents for v in views])
    chosen = start
    for _ in range(3):
        m, t = models[index, chosen].reshape(-1, 3), extents.reshape(-1)
        x = np.clip(np.linalg.lstsq(m, t, rcond=None)[0], 1e-9, None)
        if ratios is not None:
            # The outline cannot part length from height when both project alike; the
            # proportions can, weighted as SIZE_SPREAD against the fit's misfit.
            misfit = max(float(np.sqrt(np.mean((m @ x - t) ** 2) / np.mean(t ** 2))), 0.02)
            prior = (np.sqrt(len(t)) * misfit / SIZE_SPREAD
                     * np.array([[-ratios[1], 1.0, 0.0], [-ratios[2], 0.0, 1.0]]))
            x = np.clip(np.linalg.lstsq(np.vstack([m, prior]), np.concatenate([t, [0, 0]]),
                                        rcond=None)[0], 1e-9, None)
        if x[1] > x[0]:  # the length is the longer horizontal: turn a quarter
            x[[0, 1]] = x[[1, 0]]
            chosen = (chosen + YAW_BINS // 2) % YAW_BINS
        misfit = np.sum((np.einsum("fgjk,k->fgj", models, x) - extents[:, None, :]) ** 2,
                        axis=2) / np.sum(extents ** 2, axis=1, keepdims=True)
        chosen = choose(misfit)
    return chosen


def _ground_distance(distance: np.ndarray, rows: Sequence[ClusterFit], eyes: np.ndarray,
                     sight: np.ndarray, ups: np.ndarray, dims: np.ndarray, weight: float
                     ) -> np.ndarray:
    """``distance (F,)`` moved by ``weight`` towards where each frame's sight line
    (``sight (F, 3)`` from ``eyes (F, 3)``) puts the box's centre half its height above
    the ground around the mask; frames without ground, or whose sight line runs within
    about 11 degrees of the horizon (a small height error moves the meeting far), keep
    theirs."""
    out = distance.copy()
    for i, f in enumerate(rows):
        down = -float(sight[i] @ ups[i])
        if f.ground is None or down < 0.2:
            continue
        meet = (float(eyes[i] @ ups[i]) - (f.ground + dims[i, 2] / 2)) / down
        if meet > 0:
            out[i] = (1 - weight) * distance[i] + weight * meet
    return out


def _track_dims(frame_dims: np.ndarray, along: np.ndarray, ratios: np.ndarray | None,
                size: np.ndarray | None = None) -> np.ndarray:
    """One (length, width, height) (3,) from the frames' extents ``frame_dims (F, 3)``,
    each axis weighted by how far it lies across the view (``along (F, 3)``: the ray's
    cosine with each axis), pulled towards the species' proportions ``ratios`` where the
    views show an axis little (in log space)."""
    weight = (1 - along ** 2) ** 2
    dims = np.array([weighted_median(frame_dims[:, k], weight[:, k]) for k in range(3)])
    if ratios is None:
        return dims
    shown = weight.mean(axis=0)
    implied = np.exp(np.mean(np.log(dims / ratios)))  # the length the three agree on
    if size is not None:
        # The species' length in units: as much weight as one well-seen axis has.
        implied = np.exp((np.log(implied) * shown.sum() + np.log(size[0]))
                         / (shown.sum() + 1.0))
    trust = shown / (shown + SIZE_SPREAD)
    return np.exp(trust * np.log(dims) + (1 - trust) * np.log(implied * ratios))


def fit_track(fits: Sequence[ClusterFit], settings: FitSettings = FitSettings(), *,
              species: str | None = None, metres_per_unit: float | None = None
              ) -> list[TrackBox]:
    """The boxes of one track's clusters ``fits`` (in frame order, one per frame, each with
    its frame's ``up`` and ``eye``), under ``settings``; ``species`` (the track's class)
    names its size prior (`wildlift.annotate.priors`), which ``metres_per_unit`` (the
    video's `wildlift.annotate.scale`) puts in units. docs/fitting.md gives the steps."""
    rows = [f for f in fits if len(f.points_world) >= 4]
    if not rows:
        return []
    frames = np.array([f.frame for f in rows], dtype=float)
    if (np.diff(frames) <= 0).any():
        raise InputError("fit_track needs one cluster per frame, in frame order")
    ups = np.array([unit(np.asarray(f.up if f.up is not None else (0.0, 0.0, 1.0), float),
                         "up") for f in rows])
    eyes = np.array([np.asarray(f.eye, float) for f in rows])
    points = [np.asarray(f.points_world, dtype=float) for f in rows]
    views = [frame_view(p, e, trim=settings.trim) for p, e in zip(points, eyes, strict=True)]
    ratios = proportions(species) if settings.shape_prior else None

    # 1. Yaw: PCA's horizontal axis per frame, weighted by how elongated the cluster is,
    # chosen for the whole track at once.
    yaws = np.arange(YAW_BINS) * np.pi / YAW_BINS
    rotations = np.array([_yaw_axes(u, yaws) for u in ups])  # (F, G, 3, 3)
    majors = [horizontal_axis(p, u) for p, u in zip(points, ups, strict=True)]
    major = np.array([_yaw_of(a, u) for (a, _), u in zip(majors, ups, strict=True)])
    elongation = np.array([e for _, e in majors])
    turn_cost = (np.pi / YAW_BINS / np.radians(settings.turn_deg)) ** 2

    def choose(unary: np.ndarray) -> np.ndarray:
        unary = unary / max(float(np.median(unary.min(axis=1))), 1e-9)
        if settings.smooth_yaw and len(rows) > 1:
            return chain_argmin(unary, np.diff(frames), turn_cost)
        return np.argmin(unary, axis=1)

    chosen = choose(elongation[:, None] * np.sin(yaws[None, :] - major[:, None]) ** 2)
    if settings.yaw_from == "silhouette":
        chosen = _outline_yaws(views, rotations, chosen, choose, ratios)
    R = rotations[np.arange(len(rows)), chosen]  # (F, 3, 3)

    # 2. Size: the extents along the chosen axes, one per track.
    rays = np.array([v.ray for v in views])
    along = np.einsum("fk,fkj->fj", rays, R)  # the ray's cosine with each box axis
    local = [p @ r for p, r in zip(points, R, strict=True)]
    lo, hi = np.array([np.quantile(q, [settings.trim, 1 - settings.trim], axis=0)
                       for q in local]).transpose(1, 0, 2)
    frame_dims = np.maximum(hi - lo, 1e-9)
    if settings.track_dims:
        size = None
        if settings.size_prior and metres_per_unit and ratios is not None:
            size = size_prior(species) / metres_per_unit
        box_dims = np.broadcast_to(_track_dims(frame_dims, along, ratios, size),
                                   frame_dims.shape)
    else:
        box_dims = frame_dims

    # 3. Centre: across the view the outline's centre (exact), along it the near surface
    # plus the body's half-depth there.
    q = settings.range_quantile
    ranges = [np.linalg.norm(p - e, axis=1) for p, e in zip(points, eyes, strict=True)]
    if settings.amodal:
        # An ellipsoid's nearest share q of the visible surface lies within sqrt(1 - q)
        # of its half-depth in front of its centre (docs/fitting.md §3).
        half_depth = 0.5 * np.sqrt(np.sum((box_dims * along) ** 2, axis=1))
        distance = np.array([np.quantile(r, q) for r in ranges]) + np.sqrt(1 - q) * half_depth
    else:  # the middle of the visible points, as a box fitted to them has it
        distance = np.array([np.mean(np.quantile(r, [settings.trim, 1 - settings.trim]))
                             for r in ranges])
    offsets = np.einsum("fi,fij->fj", np.array([v.center for v in views]),
                        np.array([v.across for v in views]))
    sight = rays + offsets / np.array([v.distance for v in views])[:, None]
    sight /= np.linalg.norm(sight, axis=1, keepdims=True)
    if settings.ground_range > 0:
        distance = _ground_distance(distance, rows, eyes, sight, ups, box_dims,
                                    settings.ground_range)
    centers = eyes + sight * distance[:, None]

    # 4. Heading: the motion across the rays, where positions are exact; each frame's
    # distance jitters with the reconstruction's per-frame scale, so the motion sees the
    # distances smoothed over the track.
    moving = centers
    if settings.steady_motion and len(rows) >= 3:
        jitter = max(_jitter(distance[:, None]), 1e-9)
        steady = rts_smooth(frames, distance[:, None], np.full(len(rows), jitter ** 2),
                            settings.smoothing * jitter ** 2)[:, 0]
        moving = eyes + sight * steady[:, None]
    prior = None
    if settings.head_weight > 0:
        # Clipped: a unit ray's cosine can exceed 1 by rounding, and a negative base has
        # no real power.
        across = np.clip(1 - along[:, 0] ** 2, 0.0, 1.0) ** settings.head_across
        prior = settings.head_weight * across * np.array([
            head_evidence((p - c) @ r, d, species)
            for p, c, r, d in zip(points, centers, R, box_dims, strict=True)])
    signs, heading = propose_heading(moving, R[:, :, 0], ups, frames=frames,
                                     half_window=settings.motion_window, prior=prior)
    R = apply_heading(R, signs)
    out = []
    for i, f in enumerate(rows):
        box = Box(centers[i], box_dims[i], R[i])
        inside = np.all(np.abs((points[i] - box.center) @ box.rotation) <= box.dims / 2
                        + 1e-9, axis=1)
        out.append(TrackBox(int(f.frame), box, float(heading[i]), float(inside.mean()),
                            len(points[i]), silhouette_agreement(views[i], R[i], box_dims[i])))
    return out


def _yaw_of(axis: np.ndarray, up: np.ndarray) -> float:
    e1, e2 = _horizontal_basis(up)
    return float(np.arctan2(axis @ e2, axis @ e1) % np.pi)
