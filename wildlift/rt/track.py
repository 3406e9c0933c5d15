"""3D tracking: Kalman-filtered association of lifted clusters into persistent identities.

Each track carries a constant-velocity Kalman filter on its centroid. Per frame, every
track (active and dormant) is predicted one frame ahead; detections are assigned to
active tracks by the Hungarian algorithm on the paper's cost

    C(d, tau) = lambda_3d * ||c_d - c_pred|| / delta + lambda_2d * (1 - IoU(M_d, M_tau)),

where M_tau is the track's last matched mask. A pair is valid only when

    same class  and  dist <= delta
                and  (IoU >= iou_threshold  or  dist < soft_gate_distance * delta),

the soft gate letting close 3D evidence override a 2D mask that changed with viewpoint;
so a valid cost never exceeds lambda_3d + lambda_2d. Detections left over are offered to
dormant tracks of their class within ``reid_factor * delta``, nearest pair first, each
dormant track taken at most once; the rest start new tracks. An active track unmatched in
``k_miss`` consecutive frames becomes dormant at the end of the last of them; a dormant
track unmatched in ``k_dormant`` further frames is removed at the end of the last of them.

A new track is tentative until its evidence reaches ``birth_evidence``: the sum over its
detections of the detection's score times its 3D consistency (1 - distance / delta to the
prediction, 1 for the first). A tentative track is never dormant: unmatched in
``tentative_misses`` consecutive frames it ends, and a track that never confirms is no
identity: `track` gives its detections no track and says why (none is lost). The paper
has no such state; ``birth_evidence`` 0 confirms every track at its birth.

With ``along_ray_weight`` below 1 (and each observation's camera centre), the part of a
distance along the observation's viewing ray counts at that weight, in the gates, the cost
and the evidence: a reconstruction's depth errs along its rays, its directions do not.

``delta`` is ``delta_max`` in reconstruction units ("absolute", the paper) or ``delta_max``
times the running median animal size ("normalised"). In normalised mode the noise
variances are in squared median sizes too, so scaling the whole reconstruction changes
nothing.
"""

from __future__ import annotations

import bisect
import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from wildlift.errors import InputError
from wildlift.rt.lift import Box, mask_crop, mask_shape

SCALE_MODES = ("absolute", "normalised")
# Cost of an excluded pair, dropped after solving: far above any valid cost, so the solver
# first matches as many valid pairs as it can, then minimises their total cost.
_INVALID = 1e6


@dataclass(frozen=True)
class TrackerConfig:
    """The tracker's settings (gating: the module's text). The defaults are the paper's
    except these, measured on held-out flights (README, WildLIFT-RT): normalised gates,
    births at evidence 1, the along-ray weight 0.25, and a track that gives up after 10
    unmatched frames and is dormant for one, because the stitching pass
    (`wildlift.rt.stitch`), which sees the whole video, re-identifies better than the
    dormant pool. `paper` gives the paper's own.

    Lengths are reconstruction units, variances their squares, in "absolute" mode; in
    "normalised" mode they are in units of the median of every observation's size seen
    so far (this frame's included). The initial covariance of a new track (not in the
    paper) is the prior implementation's: position variance 1.0, velocity variance 10.0,
    so a new track's velocity is learnt from its first few matches.
    """

    delta_max: float = 8.0
    lambda_3d: float = 0.7
    lambda_2d: float = 0.3
    iou_threshold: float = 0.15
    soft_gate_distance: float = 0.3  # as a share of delta
    k_miss: int = 10
    k_dormant: int = 1
    reid_factor: float = 2.0
    position_variance: float = 0.5  # Q, per frame
    velocity_variance: float = 0.1  # Q, per frame
    measurement_variance: float = 1.0  # R
    dt: float = 1.0  # frames
    initial_position_variance: float = 1.0
    initial_velocity_variance: float = 10.0
    scale_mode: str = "normalised"
    birth_evidence: float = 1.0
    tentative_misses: int = 2
    along_ray_weight: float = 0.25

    @classmethod
    def paper(cls, **changes: Any) -> TrackerConfig:
        """The paper's tracker: gates in reconstruction units, every detection an
        identity, every direction alike."""
        return cls(**{"scale_mode": "absolute", "birth_evidence": 0.0,
                      "along_ray_weight": 1.0, "k_miss": 20, "k_dormant": 100, **changes})

    def __post_init__(self) -> None:
        if self.scale_mode not in SCALE_MODES:
            raise InputError(f"scale_mode must be one of {SCALE_MODES}, got {self.scale_mode!r}")
        if not self.birth_evidence >= 0:
            raise InputError(f"birth_evidence must be >= 0, got {self.birth_evidence}")
        if not 0 < self.along_ray_weight <= 1:
            raise InputError(f"along_ray_weight must be in (0, 1], got {self.along_ray_weight}")
        if self.tentative_misses < 1:
            raise InputError(f"tentative_misses must be >= 1, got {self.tentative_misses}")
        if self.k_miss < 1 or self.k_dormant < 1:
            raise InputError(f"k_miss and k_dormant must be >= 1, got {self.k_miss}, "
                             f"{self.k_dormant}")
        positive = ("delta_max", "reid_factor", "dt", "measurement_variance",
                    "initial_position_variance", "initial_velocity_variance")
        for name in positive:
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be > 0, got {getattr(self, name)}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings, recorded with the run's events."""
        return asdict(self)


class KalmanCV3D:
    """A constant-velocity Kalman filter on the state s = [c, c_dot] (6,).

    F = [[I, dt I], [0, I]], H = [I, 0], Q = diag(q_pos I, q_vel I), R = r I. The update
    uses the Joseph form, which keeps P symmetric positive definite under rounding. The
    ``variance_scale`` arguments multiply Q, R and the initial P (the tracker's
    normalised mode: variances in squared median animal sizes).
    """

    def __init__(self, position: np.ndarray, *, dt: float = 1.0,
                 position_variance: float = 0.5, velocity_variance: float = 0.1,
                 measurement_variance: float = 1.0, initial_position_variance: float = 1.0,
                 initial_velocity_variance: float = 10.0, variance_scale: float = 1.0) -> None:
        eye = np.eye(3)
        self.F = np.block([[eye, dt * eye], [np.zeros((3, 3)), eye]])
        self.H = np.hstack([eye, np.zeros((3, 3))])
        self.Q = np.diag([position_variance] * 3 + [velocity_variance] * 3)
        self.R = measurement_variance * eye
        self.x = np.concatenate([np.asarray(position, dtype=float), np.zeros(3)])
        self.P = variance_scale * np.diag([initial_position_variance] * 3
                                          + [initial_velocity_variance] * 3)

    @classmethod
    def from_config(cls, position: np.ndarray, config: TrackerConfig,
                    variance_scale: float = 1.0) -> KalmanCV3D:
        return cls(position, dt=config.dt, position_variance=config.position_variance,
                   velocity_variance=config.velocity_variance,
                   measurement_variance=config.measurement_variance,
                   initial_position_variance=config.initial_position_variance,
                   initial_velocity_variance=config.initial_velocity_variance,
                   variance_scale=variance_scale)

    @property
    def position(self) -> np.ndarray:
        return self.x[:3]

    @property
    def velocity(self) -> np.ndarray:
        return self.x[3:]

    def predict(self, variance_scale: float = 1.0) -> None:
        """s <- F s, P <- F P F^T + Q."""
        self.x = self.F @ self.x
        self.P = self.F @ self.P @ self.F.T + variance_scale * self.Q

    def update(self, z: np.ndarray, variance_scale: float = 1.0) -> None:
        """Correct with a measured centroid z (3,)."""
        R = variance_scale * self.R
        S = self.H @ self.P @ self.H.T + R
        K = np.linalg.solve(S, self.H @ self.P).T  # P H^T S^-1, S and P symmetric
        self.x = self.x + K @ (np.asarray(z, dtype=float) - self.H @ self.x)
        A = np.eye(6) - K @ self.H
        self.P = A @ self.P @ A.T + K @ R @ K.T


@dataclass(frozen=True)
class Observation:
    """A lifted detection: ``centroid (3,)`` in reconstruction units, ``mask`` bool (H, W)
    or COCO RLE at the video's resolution, ``size`` the cluster's largest extent,
    ``score`` the segmenter's, in [0, 1]."""

    frame: int
    det_index: int
    class_name: str
    centroid: np.ndarray
    mask: np.ndarray | Mapping
    size: float
    score: float = 1.0
    eye: np.ndarray | None = None
    """(3,) the frame's camera centre, world frame: along its ray a distance counts
    ``along_ray_weight`` (None: every direction alike)."""


@dataclass(frozen=True)
class Assignment:
    """Detection ``det_index`` of ``frame`` belongs to track ``track_id`` (from 1);
    ``reidentified`` when it brought a dormant track back; ``cost`` the pair's cost
    (the same formula for a re-identification), None for a new track. `track` gives the
    detections of a track that never confirmed ``track_id`` None and the ``reason``."""

    frame: int
    det_index: int
    track_id: int | None
    reidentified: bool
    cost: float | None
    reason: str | None = None


class _Mask:
    """An observation's mask, read on first use: its box and the pixels inside it (an RLE
    expanded over its own columns only), once per observation."""

    def __init__(self, mask: np.ndarray | Mapping) -> None:
        self._source = mask
        self.shape = mask_shape(mask)

    @cached_property
    def read(self) -> tuple[Box, np.ndarray] | None:
        return mask_crop(self._source)

    @cached_property
    def area(self) -> int:
        return int(np.count_nonzero(self.read[1]))


def _mask_iou(a: _Mask, b: _Mask) -> float:
    """IoU of two masks from their boxes' pixels: the intersection is counted on the
    overlap of the boxes, each area on its own box."""
    if a.shape != b.shape:
        raise InputError(f"masks of {a.shape} and {b.shape} cannot be compared")
    if a.read is None or b.read is None:
        return 0.0
    (ay0, ay1, ax0, ax1), crop_a = a.read
    (by0, by1, bx0, bx1), crop_b = b.read
    y0, y1, x0, x1 = max(ay0, by0), min(ay1, by1), max(ax0, bx0), min(ax1, bx1)
    if y0 >= y1 or x0 >= x1:
        return 0.0
    intersection = np.count_nonzero(crop_a[y0 - ay0:y1 - ay0, x0 - ax0:x1 - ax0]
                                    & crop_b[y0 - by0:y1 - by0, x0 - bx0:x1 - bx0])
    return intersection / (a.area + b.area - intersection)


@dataclass
class _Track:
    track_id: int
    class_name: str
    kalman: KalmanCV3D
    mask: _Mask
    evidence: float
    confirmed: bool
    hits: int = 1
    misses: int = 0  # consecutive unmatched frames while active
    dormant_for: int = 0  # unmatched frames since it became dormant
    dormant: bool = False


@dataclass
class _Unit:
    """The length unit of the gates: 1, or the running median of observed sizes."""

    normalised: bool
    sizes: list[float] = field(default_factory=list)

    def add(self, observations: Sequence[Observation]) -> None:
        if not self.normalised:
            return
        for obs in observations:
            if not (np.isfinite(obs.size) and obs.size > 0):
                raise InputError(f"frame {obs.frame} detection {obs.det_index}: size must be "
                                 f"> 0 in normalised mode, got {obs.size}")
        for obs in observations:
            bisect.insort(self.sizes, float(obs.size))

    @property
    def value(self) -> float:
        if not self.normalised or not self.sizes:
            return 1.0
        n = len(self.sizes)
        return 0.5 * (self.sizes[(n - 1) // 2] + self.sizes[n // 2])


class Tracker:
    """The tracker's state between frames; `step` takes one sampled frame, in order."""

    def __init__(self, config: TrackerConfig = TrackerConfig()) -> None:
        self.config = config
        self._tracks: dict[int, _Track] = {}
        self._next_id = 1
        self._unit = _Unit(config.scale_mode == "normalised")
        self._steps = 0
        self._frame_offset: int | None = None  # frame - step, fixed by the first observation
        self._ended: dict[int, _Track] = {}  # tentative tracks that ended unconfirmed

    @property
    def active_ids(self) -> tuple[int, ...]:
        return tuple(t.track_id for t in self._tracks.values() if not t.dormant)

    @property
    def dormant_ids(self) -> tuple[int, ...]:
        return tuple(t.track_id for t in self._tracks.values() if t.dormant)

    def never_confirmed(self) -> dict[int, tuple[int, float]]:
        """Track id -> (detections, evidence) of every track so far that has not (yet)
        confirmed: ended or still tentative."""
        tracks = [*self._ended.values(), *self._tracks.values()]
        return {t.track_id: (t.hits, t.evidence) for t in tracks if not t.confirmed}

    def position(self, track_id: int) -> np.ndarray:
        """The track's current centroid estimate (3,)."""
        return self._tracks[track_id].kalman.position.copy()

    def step(self, observations: Sequence[Observation]) -> list[Assignment]:
        """Advance one frame (an empty sequence is a frame without detections) and assign
        each observation a track; returns the assignments in ``observations`` order."""
        centroids = self._check(observations)
        self._unit.add(observations)
        self._steps += 1
        cfg = self.config
        unit = self._unit.value
        variance_scale = unit * unit
        delta = cfg.delta_max * unit
        for track in self._tracks.values():
            track.kalman.predict(variance_scale)

        masks = [_Mask(obs.mask) for obs in observations]
        matches = self._associate(observations, masks, centroids, delta)
        matches.update(self._reidentify(observations, masks, centroids, delta, set(matches)))

        out = []
        matched_ids = set()
        for i, obs in enumerate(observations):
            if i in matches:
                track, cost, distance = matches[i]
                out.append(Assignment(obs.frame, obs.det_index, track.track_id, track.dormant,
                                      cost))
                if not track.confirmed:
                    track.hits += 1
                    track.evidence += obs.score * max(0.0, 1.0 - distance / delta)
                    track.confirmed = track.evidence >= cfg.birth_evidence
                track.kalman.update(centroids[i], variance_scale)
                track.mask, track.misses, track.dormant_for, track.dormant = masks[i], 0, 0, False
            else:
                track = _Track(self._next_id, obs.class_name,
                               KalmanCV3D.from_config(centroids[i], cfg, variance_scale), masks[i],
                               evidence=obs.score, confirmed=obs.score >= cfg.birth_evidence)
                self._tracks[track.track_id] = track
                self._next_id += 1
                out.append(Assignment(obs.frame, obs.det_index, track.track_id, False, None))
            matched_ids.add(track.track_id)
        self._age(matched_ids)
        return out

    def _check(self, observations: Sequence[Observation]) -> np.ndarray:
        """The observations' centroids (D, 3), once they are known to be finite and of the
        frame this step is due. Frames must come one per step: dt is one sampled frame
        (skipping empty frames would silently stretch it, the prior implementation's bug)."""
        for obs in observations:
            if np.shape(obs.centroid) != (3,) or not np.isfinite(obs.centroid).all():
                raise InputError(f"frame {obs.frame} detection {obs.det_index}: the centroid "
                                 f"must be a finite (3,) vector, got {obs.centroid!r}")
        if self.config.along_ray_weight < 1.0 and any(o.eye is None for o in observations):
            raise InputError("along_ray_weight below 1 needs each observation's camera "
                             "centre (eye)")
        centroids = np.array([obs.centroid for obs in observations], dtype=float).reshape(-1, 3)
        frames = {obs.frame for obs in observations}
        if len(frames) > 1:
            raise InputError(f"one step takes one frame's observations, got frames "
                             f"{sorted(frames)}")
        if not frames:
            return centroids
        frame = frames.pop()
        if self._frame_offset is None:
            self._frame_offset = frame - self._steps
        elif frame - self._steps != self._frame_offset:
            expected = self._frame_offset + self._steps
            raise InputError(f"frame {frame} given where frame {expected} is due: step every "
                             f"sampled frame in order, empty ones included")
        return centroids

    def _distances(self, centroids: np.ndarray, observations: Sequence[Observation],
                   predicted: np.ndarray) -> np.ndarray:
        """(D, A) distances from ``centroids (D, 3)`` to ``predicted (A, 3)``, the part
        along each observation's viewing ray weighted by ``along_ray_weight``: a
        reconstruction's depth errs along the rays, its directions do not."""
        diff = centroids[:, None] - predicted[None]
        w = self.config.along_ray_weight
        if w == 1.0:  # `_check` made sure every observation has its eye otherwise
            return np.linalg.norm(diff, axis=-1)
        rays = centroids - np.array([o.eye for o in observations], dtype=float)
        rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-12)
        along = np.einsum("dak,dk->da", diff, rays)
        across2 = np.maximum(np.sum(diff ** 2, axis=-1) - along ** 2, 0.0)
        return np.sqrt(across2 + (w * along) ** 2)

    def _cost(self, mask: _Mask, track: _Track, distance: float, delta: float
              ) -> tuple[float, float]:
        """The pair's cost and its masks' IoU."""
        iou = _mask_iou(mask, track.mask)
        cfg = self.config
        return cfg.lambda_3d * distance / delta + cfg.lambda_2d * (1.0 - iou), iou

    def _associate(self, observations: Sequence[Observation], masks: list[_Mask],
                   centroids: np.ndarray, delta: float
                   ) -> dict[int, tuple[_Track, float, float]]:
        """Hungarian assignment of observations to active tracks over the valid pairs:
        observation -> (track, the pair's cost, its distance)."""
        active = [t for t in self._tracks.values() if not t.dormant]
        if not observations or not active:
            return {}
        predicted = np.array([t.kalman.position for t in active])  # (A, 3)
        distance = self._distances(centroids, observations, predicted)  # (D, A)
        cost = np.full(distance.shape, _INVALID)
        soft_gate = self.config.soft_gate_distance * delta
        for i, j in zip(*np.nonzero(distance <= delta), strict=True):
            if observations[i].class_name != active[j].class_name:
                continue
            pair_cost, iou = self._cost(masks[i], active[j], distance[i, j], delta)
            if iou >= self.config.iou_threshold or distance[i, j] < soft_gate:
                cost[i, j] = pair_cost
        rows, cols = linear_sum_assignment(cost)
        return {int(i): (active[j], float(cost[i, j]), float(distance[i, j]))
                for i, j in zip(rows, cols, strict=True) if cost[i, j] < _INVALID}

    def _reidentify(self, observations: Sequence[Observation], masks: list[_Mask],
                    centroids: np.ndarray, delta: float, taken: set[int]
                    ) -> dict[int, tuple[_Track, float, float]]:
        """Left-over observations to dormant tracks of their class within reid_factor *
        delta, nearest pair first, each track at most once."""
        dormant = [t for t in self._tracks.values() if t.dormant]
        free = [i for i in range(len(observations)) if i not in taken]
        if not dormant or not free:
            return {}
        predicted = np.array([t.kalman.position for t in dormant])  # (T, 3)
        distance = self._distances(centroids[free], [observations[i] for i in free],
                                   predicted)
        limit = self.config.reid_factor * delta
        near = zip(*np.nonzero(distance <= limit), strict=True)
        pairs = sorted((distance[a, b], free[a], b) for a, b in near
                       if observations[free[a]].class_name == dormant[b].class_name)
        out: dict[int, tuple[_Track, float, float]] = {}
        used: set[int] = set()
        for d, i, b in pairs:
            if i in out or b in used:
                continue
            used.add(b)
            out[i] = (dormant[b], self._cost(masks[i], dormant[b], d, delta)[0], float(d))
        return out

    def _age(self, matched_ids: set[int]) -> None:
        """Count a miss for every unmatched track; demote and remove on the thresholds."""
        cfg = self.config
        for track_id in list(self._tracks):
            track = self._tracks[track_id]
            if track_id in matched_ids:
                continue
            if track.dormant:
                track.dormant_for += 1
                if track.dormant_for >= cfg.k_dormant:
                    del self._tracks[track_id]
            elif not track.confirmed:
                track.misses += 1
                if track.misses >= cfg.tentative_misses:
                    self._ended[track_id] = self._tracks.pop(track_id)
            else:
                track.misses += 1
                track.dormant = track.misses >= cfg.k_miss


def track(frames: Iterable[Sequence[Observation]],
          config: TrackerConfig = TrackerConfig()) -> list[Assignment]:
    """Track every sampled frame in order (empty frames included, so dt stays one frame);
    the assignments of all frames, frame by frame. Annotation is offline, so a track is
    judged on all of its detections: those of a track that never confirmed get no track
    and the reason."""
    tracker = Tracker(config)
    out = [a for observations in frames for a in tracker.step(observations)]
    failed = tracker.never_confirmed()
    if not failed:
        return out
    def reason(hits: int, evidence: float) -> str:
        return (f"tentative track never confirmed: {hits} detection{'s' * (hits != 1)}, "
                f"evidence {evidence:.2f} < {config.birth_evidence:g}")

    return [a if a.track_id not in failed else dataclasses.replace(
        a, track_id=None, reidentified=False, reason=reason(*failed[a.track_id]))
        for a in out]
