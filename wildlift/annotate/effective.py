"""The one rule for a track's effective boxes and face labels (docs/architecture.md §5),
as pure code.

A frame's base box is its latest explicit edit, else the automatic fit, with the track's
size where a person set one for the whole track (`TrackDimsSet`). Frames strictly
between two consecutive full keyframes that carry no explicit edit of their own take the
LERP/SLERP of the two keyframes' base boxes. Face labels at a frame come from the nearest
labelled frame, carried through the box axes (so a PCA axis swap or flip between the two
frames does not swap the labels); a track nobody labelled gets the automatic labels.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from wildlift.annotate.faces import auto_labels, nearest_keyframe, transfer_labels_many
from wildlift.annotate.interpolate import keyframe_fill
from wildlift.geometry import quat_to_matrix

BoxValue = tuple[np.ndarray, np.ndarray, np.ndarray]  # center (3,), dims (3,), quat wxyz (4,)


@dataclass
class TrackState:
    """What is known of one track: automatic fits (and the tracker track whose detection
    each was fitted to), explicit edits (with their source), keyframes (frame -> "full" |
    "semantic") and labelled frames (frame -> 6 labels on that frame's box axes)."""

    fits: dict[int, BoxValue] = field(default_factory=dict)
    detected: dict[int, int] = field(default_factory=dict)
    confidence: dict[int, float | None] = field(default_factory=dict)
    """The fit's confidence per fitted frame (None: a fit from before it was measured)."""
    silhouette: dict[int, float | None] = field(default_factory=dict)
    """The fit's silhouette agreement per fitted frame (None: not measured)."""
    edits: dict[int, tuple[BoxValue, str]] = field(default_factory=dict)
    keyframes: dict[int, str] = field(default_factory=dict)
    labels: dict[int, dict[str, str]] = field(default_factory=dict)
    dims: np.ndarray | None = None
    """(3,) the size a person set for the whole track, which its automatic boxes take;
    None: each keeps the fit's."""

    def base(self, frame: int) -> tuple[BoxValue, str] | None:
        if frame in self.edits:
            return self.edits[frame]
        if frame in self.fits:
            center, dims, quat = self.fits[frame]
            return (center, dims if self.dims is None else self.dims, quat), "auto"
        return None

    def full_keyframes(self) -> list[int]:
        """Full keyframes that have a base box to interpolate from, in order."""
        return sorted(f for f, mode in self.keyframes.items()
                      if mode == "full" and self.base(f) is not None)

    def frames(self) -> list[int]:
        """Every frame with a box: fitted, edited, or between two full keyframes."""
        keys = self.full_keyframes()
        span = set(range(keys[0], keys[-1] + 1)) if len(keys) >= 2 else set()
        return sorted(set(self.fits) | set(self.edits) | span)


@dataclass(frozen=True)
class EffectiveBox:
    frame: int
    center: np.ndarray
    dims: np.ndarray
    quat_wxyz: np.ndarray
    source: str  # auto, edited (or the edit's own source), interpolated
    keyframe: str  # none, full, semantic


def effective_boxes(state: TrackState, frames: Iterable[int] | None = None
                    ) -> list[EffectiveBox]:
    """The effective box of each of ``frames`` (default: all of the track's), in order."""
    wanted = sorted(set(state.frames()) if frames is None else set(frames) & set(state.frames()))
    keys = state.full_keyframes()
    free = np.array([f for f in wanted if f not in state.edits], dtype=np.int64)
    fill = keyframe_fill(free, [(k, *state.base(k)[0]) for k in keys])
    filled = {int(f): (c, d, q) for f, c, d, q in zip(fill.frames, fill.center, fill.dims,
                                                      fill.quat_wxyz, strict=True)}
    out = []
    for f in wanted:
        mode = state.keyframes.get(f, "none")
        if f in filled:
            c, d, q = filled[f]
            out.append(EffectiveBox(f, c, d, q, "interpolated", mode))
            continue
        base = state.base(f)
        if base is None:
            continue
        (c, d, q), source = base
        out.append(EffectiveBox(f, np.asarray(c, float), np.asarray(d, float),
                                np.asarray(q, float), source, mode))
    return out


def effective_labels(state: TrackState, boxes: Iterable[EffectiveBox]
                     ) -> list[tuple[int, dict[str, str], str]]:
    """``(frame, labels, source)`` for each box: source "auto" (nobody labelled the
    track), "keyframe" (labelled at this frame) or "transferred"."""
    boxes = list(boxes)
    labelled = sorted(f for f in state.labels if state.base(f) is not None or f in state.fits)
    if not labelled:
        return [(b.frame, auto_labels(), "auto") for b in boxes]
    keys = np.array(labelled)
    nearest = keys[nearest_keyframe(np.array([b.frame for b in boxes]), keys)] if boxes else []
    out: list[tuple[int, dict[str, str], str] | None] = [None] * len(boxes)
    frames = np.array([b.frame for b in boxes])
    for k in np.unique(nearest).tolist():
        base = state.base(k)
        mine = nearest == k
        take = np.nonzero(mine & (frames != k))[0].tolist()
        for i in np.nonzero(mine & (frames == k))[0].tolist():
            out[i] = (boxes[i].frame, dict(state.labels[k]), "keyframe")
        if take:
            moved = transfer_labels_many(
                state.labels[k], quat_to_matrix(base[0][2]),
                quat_to_matrix(np.array([boxes[i].quat_wxyz for i in take])))
            for i, lab in zip(take, moved, strict=True):
                out[i] = (boxes[i].frame, lab, "transferred")
    return out  # type: ignore[return-value]  # every slot is filled above


def affected_frames(state_before: TrackState, state_after: TrackState, frame: int
                    ) -> tuple[int, int]:
    """The inclusive frame range whose boxes an event at ``frame`` can change: the frame
    itself, or, when it is (or was) a full keyframe, the span to its neighbouring full
    keyframes, which interpolate from it."""
    lo = hi = frame
    for state in (state_before, state_after):
        keys = state.full_keyframes()
        if frame in keys:
            i = keys.index(frame)
            lo = min(lo, keys[i - 1] if i > 0 else frame)
            hi = max(hi, keys[i + 1] if i + 1 < len(keys) else frame)
    return lo, hi


def affected_label_frames(state: TrackState, frame: int, first: int, last: int
                          ) -> tuple[int, int]:
    """The inclusive range whose labels a change of the labels at ``frame`` can change:
    to the neighbouring labelled frames (the whole track, ``first``..``last``, if none)."""
    others = sorted(f for f in state.labels if f != frame)
    before = [f for f in others if f < frame]
    after = [f for f in others if f > frame]
    return (before[-1] if before else first, after[0] if after else last)


def route_fits(frames: Sequence[int], owners: Mapping[int, int], tracker: int) -> list[int]:
    """The track each new fit of a tracker track goes to, for its ``frames``: the track
    that holds the track's earlier fit at that frame (``owners``, frame -> track; merges
    and splits moved them), else the one holding the nearest earlier-fitted frame (the
    earlier of two as near), else the tracker track itself."""
    if not owners:
        return [tracker] * len(frames)
    known = np.array(sorted(owners))
    out = []
    for f in frames:
        if f in owners:
            out.append(owners[f])
            continue
        i = int(np.searchsorted(known, f))
        near = [known[j] for j in (i - 1, i) if 0 <= j < len(known)]
        out.append(owners[int(min(near, key=lambda k: (abs(k - f), k)))])
    return out


# --- merging two tracks -------------------------------------------------------------------

PREFER = ("kept", "merged")
"""Which box wins at a frame both tracks of a merge have: the kept track's or the merged
track's (``TracksMerged.prefer``)."""


@dataclass(frozen=True)
class MergePlan:
    """How merging track B into track A treats the frames where both have a box.

    Two boxes in one frame are two animals, so neither is ever dropped: at each such
    frame one box goes into the merged track and the other stays on (or moves to) B,
    which keeps the frames it lost. A rejected box gives way to one that is not;
    otherwise ``prefer`` decides.
    """

    overlap: tuple[int, ...]
    """Frames where both tracks have a box, ascending."""
    kept_wins: tuple[int, ...]
    """Overlap frames where A's box stays in A and B's stays on B."""
    merged_wins: tuple[int, ...]
    """Overlap frames where B's box joins A and A's box moves to B."""
    unresolved: tuple[int, ...]
    """Overlap frames that neither a rejection nor ``prefer`` decided (``prefer`` None)."""


def plan_merge(kept: dict[int, bool], merged: dict[int, bool], prefer: str | None
               ) -> MergePlan:
    """The plan for merging ``merged`` into ``kept``: each maps the frames where that track
    has a box to whether the box is rejected; ``prefer`` is one of `PREFER` or None."""
    if prefer is not None and prefer not in PREFER:
        raise ValueError(f"prefer must be one of {PREFER} or None, got {prefer!r}")
    overlap = sorted(set(kept) & set(merged))
    kept_wins, merged_wins, unresolved = [], [], []
    for f in overlap:
        if kept[f] != merged[f]:
            (merged_wins if kept[f] else kept_wins).append(f)
        elif prefer is None:
            unresolved.append(f)
        else:
            (kept_wins if prefer == "kept" else merged_wins).append(f)
    return MergePlan(tuple(overlap), tuple(kept_wins), tuple(merged_wins), tuple(unresolved))


def split_inputs(kept: dict[int, object], merged: dict[int, object], plan: MergePlan
                 ) -> tuple[dict[int, object], dict[int, object]]:
    """One input table of both tracks (frame -> row) after the merge: B's row at a frame
    joins A unless A's box wins there or A already has a row of its own there (then it
    stays on B); A's row at a frame where B's box wins moves to B. Nothing is lost:
    the two results hold every row of the two inputs."""
    to_b = set(plan.merged_wins)
    stays = set(plan.kept_wins)
    a = {f: row for f, row in kept.items() if f not in to_b}
    b = {f: row for f, row in kept.items() if f in to_b}
    for f, row in merged.items():
        if f in stays or f in a:
            b[f] = row
        else:
            a[f] = row
    return a, b


def merged_states(kept: TrackState, merged: TrackState, plan: MergePlan
                  ) -> tuple[TrackState, TrackState]:
    """Both tracks' inputs after the merge (see `split_inputs`); the kept track keeps its
    track-wide size, else takes the other's, and the other keeps its own."""
    parts = {name: split_inputs(getattr(kept, name), getattr(merged, name), plan)
             for name in ("fits", "detected", "edits", "keyframes", "labels")}
    return (TrackState(**{name: a for name, (a, _) in parts.items()},  # type: ignore[arg-type]
                       dims=kept.dims if kept.dims is not None else merged.dims),
            TrackState(**{name: b for name, (_, b) in parts.items()},  # type: ignore[arg-type]
                       dims=merged.dims))


def merge_changes(kept: TrackState, merged: TrackState, plan: MergePlan) -> tuple[int, ...]:
    """Frames whose box the merge would change or make appear, ascending: a merge only
    moves boxes between the two tracks, but a full keyframe that joins A interpolates
    over A's frames between it and A's own keyframes (and over B's, the other way)."""
    new_a, new_b = merged_states(kept, merged, plan)
    after = {name: {b.frame: b for b in effective_boxes(state)}
             for name, state in (("A", new_a), ("B", new_b))}
    expected: dict[tuple[str, int], EffectiveBox] = {}
    for b in effective_boxes(kept):
        expected["B" if b.frame in plan.merged_wins else "A", b.frame] = b
    for b in effective_boxes(merged):
        expected["B" if b.frame in plan.kept_wins else "A", b.frame] = b
    changed = set()
    for name in ("A", "B"):
        for frame, box in after[name].items():
            want = expected.get((name, frame))
            if want is None or not _same_box(want, box):
                changed.add(frame)
    changed |= {frame for name, frame in expected if frame not in after[name]}
    return tuple(sorted(changed))


def _same_box(a: EffectiveBox, b: EffectiveBox) -> bool:
    return bool(np.allclose(a.center, b.center) and np.allclose(a.dims, b.dims)
                and abs(abs(float(np.dot(a.quat_wxyz, b.quat_wxyz))) - 1.0) < 1e-9)
