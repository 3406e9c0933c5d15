"""Offline stitching: link tracklets across gaps by one global assignment over their ends.

Annotation is offline, so the whole video is known: a track that ends and one that
starts later may be one animal that was hidden, out of view or missed. Every pair (A, B)
of one class with B's first detection after A's last, within ``max_gap`` frames, is a
candidate; its displacement ``D = start(B) - end(A)`` (each end the median of its first
or last ``end_detections`` positions) is measured in the animals' own body lengths, the
part along B's first viewing ray at ``along_ray_weight`` (a reconstruction's depth errs
along its rays). A hidden animal can have gone ``speed`` body lengths per second, so a
link is valid while

    ||D - offset|| <= (tolerance + speed * gap_s) * size,

``size`` the larger of the two tracks' sizes (their track-level dimensions). ``offset``
is zero, or (with ``group``) where several animals leave and come back together (a
camera that pans away from a herd, a reconstruction whose scale changed in the gap), the
displacement they share: among the candidates that end and start within ``window``
frames of a pair's, the one offset that the most of them agree on within
``group_tolerance`` body lengths, one to one, when at least two do. A herd that walks
on while out of view, or a reconstruction that moved it, then links by its formation,
not by where each animal was last.

Where the tracks carry an appearance descriptor of their ends (`wildlift.rt.appearance`),
a pair's cost gains ``appearance_weight`` times its appearance change: the distance from
A's last descriptor to B's first over the video's typical difference between two animals
(the median distance between two tracks seen in one frame). Two neighbours whose ends are
equally near then link by which looks like which; ``appearance_gate`` can also refuse a
pair outright.

One Hungarian assignment over (ends x starts) on the cost (the residual over its
allowance, plus the appearance term) picks the links: each track continues into at most
one later track and follows at most one; a chain A, B, C is two links.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from wildlift.errors import InputError

_INVALID = 1e6


@dataclass(frozen=True)
class StitchConfig:
    """The stitching pass's settings (the module's text says what each bounds)."""

    max_gap: int = 300
    """Frames from A's last detection to B's first."""
    speed: float = 1.0
    """Body lengths per second a hidden animal may have walked (a zebra's walk is about
    0.6, its trot 1.7)."""
    tolerance: float = 1.0
    """Body lengths a link's residual may have beyond the walk."""
    along_ray_weight: float = 0.25
    end_detections: int = 5
    size_ratio: float = 1.6
    """The larger track's size over the smaller's, at most."""
    group: bool = False
    """Look for a displacement several animals share (off: with appearance weighed it
    helped no flight measured, docs/architecture.md §5.7)."""
    window: int = 15
    """Frames within which ends (starts) belong to one exit (return)."""
    group_tolerance: float = 0.75
    """Body lengths within which pairs agree on one shared displacement."""
    max_offset: float = 10.0
    """Body lengths a shared displacement may have."""
    appearance_weight: float = 2.0
    """Cost per typical difference between two animals' looks; 0 ignores appearance."""
    appearance_gate: float | None = None
    """An appearance change (in those differences) beyond which a pair is never linked;
    None: no such limit."""

    def __post_init__(self) -> None:
        if self.max_gap < 1 or self.end_detections < 1 or self.window < 0:
            raise InputError("max_gap and end_detections must be >= 1, window >= 0")
        if not 0 < self.along_ray_weight <= 1:
            raise InputError(f"along_ray_weight must be in (0, 1], got {self.along_ray_weight}")
        for name in ("speed", "tolerance", "group_tolerance", "max_offset",
                     "appearance_weight"):
            if not getattr(self, name) >= 0:
                raise InputError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.size_ratio >= 1:
            raise InputError(f"size_ratio must be >= 1, got {self.size_ratio}")
        if self.appearance_gate is not None and not self.appearance_gate > 0:
            raise InputError(f"appearance_gate must be > 0, got {self.appearance_gate}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Tracklet:
    """One track as the stitching reads it.

    ``frames (N,)`` ascending sampled frames of its detections; ``positions (N, 3)`` their
    centroids and ``eyes (N, 3)`` the cameras' centres, world frame, reconstruction units;
    ``size`` its body length (the track-level box's largest dimension), same units;
    ``appearance (2, D)`` the descriptor of its first and of its last detections (row 0
    the start, row 1 the end), or None where they could not be seen.
    """

    track_id: int
    class_name: str
    frames: np.ndarray
    positions: np.ndarray
    eyes: np.ndarray
    size: float
    appearance: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.frames)
        if n == 0:
            raise InputError(f"track {self.track_id} has no detections to stitch")
        if np.shape(self.positions) != (n, 3) or np.shape(self.eyes) != (n, 3):
            raise InputError(f"track {self.track_id}: positions and eyes must be ({n}, 3)")
        if np.any(np.diff(self.frames) <= 0):
            raise InputError(f"track {self.track_id}: frames must ascend")
        if not (np.isfinite(self.size) and self.size > 0):
            raise InputError(f"track {self.track_id}: size must be > 0, got {self.size}")
        if not (np.isfinite(self.positions).all() and np.isfinite(self.eyes).all()):
            raise InputError(f"track {self.track_id}: positions and eyes must be finite")
        if self.appearance is not None and (
                np.ndim(self.appearance) != 2 or np.shape(self.appearance)[0] != 2
                or not np.isfinite(self.appearance).all()):
            raise InputError(f"track {self.track_id}: appearance must be finite (2, D), got "
                             f"shape {np.shape(self.appearance)}")


@dataclass(frozen=True)
class Link:
    """Track ``merged`` continues track ``kept`` (it starts after ``kept`` ends); the
    ``evidence`` the link was made on, JSON-ready."""

    kept: int
    merged: int
    evidence: dict[str, Any]


def chains(links: list[Link]) -> list[Link]:
    """``links`` as merges in order: each chain from its first track, in the order its
    tracks follow one another, every link going to that first track (A <- B, B <- C:
    A <- B, A <- C). An undo of the merges then parts them last first."""
    after = {link.kept: link for link in links}
    merged = {link.merged for link in links}
    out = []
    for root in sorted(k for k in after if k not in merged):
        link = after.get(root)
        while link is not None:
            out.append(dataclasses.replace(link, kept=root))
            link = after.get(link.merged)
    return out


def _weighted(diff: np.ndarray, rays: np.ndarray, weight: float) -> np.ndarray:
    """Norms of ``diff (..., 3)`` with the part along unit ``rays (..., 3)`` at ``weight``."""
    along = np.sum(diff * rays, axis=-1)
    across2 = np.maximum(np.sum(diff * diff, axis=-1) - along * along, 0.0)
    return np.sqrt(across2 + (weight * along) ** 2)


def stitch(tracklets: Sequence[Tracklet], fps: float,
           config: StitchConfig = StitchConfig(),
           exclude: Collection[tuple[int, int]] = ()) -> list[Link]:
    """The links among ``tracklets`` (sampled at ``fps``), by kept then merged id; no
    (kept, merged) pair in ``exclude``."""
    if not fps > 0:
        raise InputError(f"fps must be > 0, got {fps}")
    if len({t.track_id for t in tracklets}) != len(tracklets):
        raise InputError("each tracklet must have its own track id")
    k, w = config.end_detections, config.along_ray_weight
    ends = np.array([np.median(t.positions[-k:], axis=0) for t in tracklets]).reshape(-1, 3)
    starts = np.array([np.median(t.positions[:k], axis=0) for t in tracklets]).reshape(-1, 3)
    rays = starts - np.array([t.eyes[0] for t in tracklets]).reshape(-1, 3)
    rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-12)
    last = np.array([t.frames[-1] for t in tracklets])
    first = np.array([t.frames[0] for t in tracklets])
    size = np.array([t.size for t in tracklets], dtype=float)

    pairs = []  # (a, b): a ends before b starts
    for a, ta in enumerate(tracklets):
        for b, tb in enumerate(tracklets):
            gap = first[b] - last[a]
            ratio = max(size[a], size[b]) / min(size[a], size[b])
            if (0 < gap <= config.max_gap and ta.class_name == tb.class_name
                    and ratio <= config.size_ratio
                    and (ta.track_id, tb.track_id) not in exclude):
                pairs.append((a, b))
    if not pairs:
        return []
    pa, pb = np.array(pairs).T
    disp = starts[pb] - ends[pa]  # (P, 3)
    length = np.maximum(size[pa], size[pb])  # (P,)
    gap = first[pb] - last[pa]
    # Body lengths; never zero, so that a residual of zero is a valid cost of zero.
    allowance = np.maximum(config.tolerance + config.speed * gap / fps, 1e-9)
    offset = np.zeros_like(disp)
    shared = np.zeros(len(pairs), dtype=int)
    if config.group:
        offset, shared = _shared_offsets(pa, pb, disp, rays[pb], length, last, first, config)
    residual = _weighted(disp - offset, rays[pb], w) / length
    ok = residual <= allowance
    change = _appearance_change(tracklets, pa, pb, config)  # (P,), NaN where unknown
    if config.appearance_gate is not None:
        ok &= ~(change > config.appearance_gate)
    cost = np.full((len(tracklets), len(tracklets)), _INVALID)
    # An unseen pair counts one typical change: neutral when no pair is seen.
    cost[pa[ok], pb[ok]] = (residual[ok] / allowance[ok] + config.appearance_weight
                            * np.where(np.isnan(change[ok]), 1.0, change[ok]))
    rows, cols = linear_sum_assignment(cost)
    index = {(a, b): i for i, (a, b) in enumerate(pairs)}
    links = []
    for a, b in zip(rows, cols, strict=True):
        if cost[a, b] >= _INVALID:
            continue
        i = index[(a, b)]
        links.append(Link(
            kept=tracklets[a].track_id, merged=tracklets[b].track_id,
            evidence={"gap_frames": int(gap[i]),
                      "distance_lengths": round(float(_weighted(disp[i], rays[b], w)
                                                      / length[i]), 3),
                      "residual_lengths": round(float(residual[i]), 3),
                      "allowed_lengths": round(float(allowance[i]), 3),
                      "shared_by": int(shared[i]),
                      "appearance_change": (None if np.isnan(change[i])
                                            else round(float(change[i]), 3)),
                      "size_ratio": round(float(max(size[a], size[b])
                                                / min(size[a], size[b])), 3)}))
    return sorted(links, key=lambda link: (link.kept, link.merged))


def _appearance_change(tracklets: Sequence[Tracklet], pa: np.ndarray, pb: np.ndarray,
                       config: StitchConfig) -> np.ndarray:
    """Each pair's appearance change (P,): A's end to B's start over the video's typical
    difference between two animals, the median distance between the descriptors of two
    tracks seen in one frame (two animals, whatever the tracker did). NaN where either
    end is unseen, or where no two seen tracks share a frame."""
    change = np.full(len(pa), np.nan)
    if config.appearance_weight == 0 and config.appearance_gate is None:
        return change
    seen = [t for t in tracklets if t.appearance is not None]
    apart = [np.linalg.norm(np.mean(s.appearance, axis=0) - np.mean(t.appearance, axis=0))
             for i, s in enumerate(seen) for t in seen[i + 1:]
             if s.frames[0] <= t.frames[-1] and t.frames[0] <= s.frames[-1]
             and len(np.intersect1d(s.frames, t.frames))]
    if not apart:
        return change
    # Floored: a video whose animals all look alike would make any change infinite.
    scale = max(float(np.median(apart)), 1e-3)
    for i, (a, b) in enumerate(zip(pa, pb, strict=True)):
        ta, tb = tracklets[a], tracklets[b]
        if ta.appearance is not None and tb.appearance is not None:
            change[i] = np.linalg.norm(tb.appearance[0] - ta.appearance[1]) / scale
    return change


def _shared_offsets(pa: np.ndarray, pb: np.ndarray, disp: np.ndarray, rays: np.ndarray,
                    length: np.ndarray, last: np.ndarray, first: np.ndarray,
                    config: StitchConfig) -> tuple[np.ndarray, np.ndarray]:
    """Each candidate pair's shared displacement (P, 3) (zero where fewer than two pairs
    agree on one) and how many pairs share it (P,)."""
    offset = np.zeros_like(disp)
    shared = np.zeros(len(pa), dtype=int)
    found: dict[tuple[int, ...], tuple[int, np.ndarray] | None] = {}
    for i in range(len(pa)):
        near = np.nonzero((np.abs(last[pa] - last[pa[i]]) <= config.window)
                          & (np.abs(first[pb] - first[pb[i]]) <= config.window))[0]
        key = tuple(near.tolist())
        if key not in found:
            found[key] = _consensus(near, pa, pb, disp, rays, length, config)
        if found[key] is not None:
            shared[i], offset[i] = found[key]
    return offset, shared


def _consensus(near: np.ndarray, pa: np.ndarray, pb: np.ndarray, disp: np.ndarray,
               rays: np.ndarray, length: np.ndarray, config: StitchConfig
               ) -> tuple[int, np.ndarray] | None:
    """The displacement the most of the pairs ``near`` share one to one (each hypothesis
    one pair's own), as (how many, their mean); None where fewer than two agree."""
    if len(near) < 2:
        return None
    w = config.along_ray_weight
    _, end_of = np.unique(pa[near], return_inverse=True)
    _, start_of = np.unique(pb[near], return_inverse=True)
    best: tuple[tuple[int, float], np.ndarray] | None = None
    for hypothesis, ray, scale in zip(disp[near], rays[near], length[near], strict=True):
        if _weighted(hypothesis, ray, w) / scale > config.max_offset:
            continue
        spread = _weighted(disp[near] - hypothesis, rays[near], w) / length[near]
        agree = spread <= config.group_tolerance
        if agree.sum() < 2:
            continue
        cost = np.full((end_of.max() + 1, start_of.max() + 1), _INVALID)
        cost[end_of[agree], start_of[agree]] = spread[agree]
        r, c = linear_sum_assignment(cost)
        taken = cost[r, c] < _INVALID
        score = (int(taken.sum()), -float(cost[r, c][taken].sum()))
        if best is None or score > best[0]:
            matched = set(zip(r[taken].tolist(), c[taken].tolist(), strict=True))
            chosen = [near[m] for m in range(len(near))
                      if agree[m] and (end_of[m], start_of[m]) in matched]
            best = (score, np.mean(disp[chosen], axis=0))
    if best is None or best[0][0] < 2:
        return None
    return best[0][0], best[1]
