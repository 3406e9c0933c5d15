"""Geometric acceptance of boxes, and the effort of a simulated annotator.

A box is *geometrically acceptable* when a careful annotator would leave its position,
size and rotation alone: 3D IoU with the true box of at least ``ACCEPT_IOU`` and a yaw
(the length axis about the true up, sign-free: a heading flip is a semantic error, fixed
by a face label) within ``ACCEPT_YAW_DEG``. The paper's acceptance was a person's
judgement; these thresholds are ours, stated so that anyone can move them.

`simulate_annotator` stands in for that person on a simulated flight: through the real
edit service it sets the true box (for that frame only) and a full keyframe at a frame
whose box is not acceptable (so the frames between keyframes are LERP/SLERP-filled by the
store's own view), and repeats until every frame of the track is acceptable. Which frame, by
``rule``:

- ``"confidence"``: what a person can do. It looks at the frames in the order of the
  fit's own ``boxes.confidence``, lowest first, and sets a keyframe at each one it finds
  unacceptable; when it has looked at every frame and some are still wrong (a keyframe's
  interpolation moved them), it starts over in the same order. ``looked`` counts the
  frames it looked at.
- ``"worst"``: an oracle that knows the truth everywhere and fixes the worst frame first
  (the least keyframes any order needs, about).

The keyframe ratio is the paper's Figure 2b figure (2.3 %).
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wildlift.errors import InputError
from wildlift.eval.boxes import matched_boxes, true_boxes_in_recon, yaw_error_deg
from wildlift.geometry import OrientedBoxes
from wildlift.session import Session, SessionLike, as_session
from wildlift.sim.emulate import ReconstructionTruth

ACCEPT_IOU = 0.5
ACCEPT_YAW_DEG = 15.0


def acceptable(iou: np.ndarray, yaw_deg: np.ndarray, *, min_iou: float = ACCEPT_IOU,
               max_yaw_deg: float = ACCEPT_YAW_DEG) -> np.ndarray:
    """(N,) bool: geometrically acceptable (see the module)."""
    return (np.asarray(iou) >= min_iou) & (np.asarray(yaw_deg) <= max_yaw_deg)


@dataclass(frozen=True)
class TrackEffort:
    """One track's annotation: ``frames`` matched to a true animal, ``accepted_before``
    of them acceptable as fitted, ``keyframes`` set (one true box and one full keyframe
    each, so ``edits`` = 2 x keyframes events), ``accepted_after`` (= frames when the
    annotator finished; less only if it gave up at ``max_keyframes``)."""

    track_id: int
    species: str
    frames: int
    accepted_before: int
    keyframes: int
    edits: int
    accepted_after: int
    rule: str = "worst"
    looked: int = 0
    """Frames the annotator looked at (each keyframe's among them); the oracle's
    keyframes only."""

    @property
    def keyframe_ratio(self) -> float:
        return self.keyframes / self.frames if self.frames else 0.0


def _track_frames(session: Session, video_id: str, flight_dir: Path
                  ) -> dict[int, list[tuple[int, int]]]:
    """track -> [(frame, true animal)] for the boxes whose detection shows an animal."""
    out: dict[int, list[tuple[int, int]]] = {}
    for row, match in matched_boxes(session, video_id, flight_dir):
        if match.track_id is not None:
            out.setdefault(row["track_id"], []).append((row["frame"], match.track_id))
    return out


def _current(session: Session, video_id: str, track_id: int, frames: Sequence[int]
             ) -> OrientedBoxes:
    with session.reading() as opened:
        rows = opened.query(
            "SELECT frame, cx, cy, cz, l, w, h, qw, qx, qy, qz FROM boxes WHERE video_id = ? "
            "AND track_id = ? AND frame IN (SELECT unnest(?::BIGINT[])) ORDER BY frame",
            [video_id, track_id, list(frames)]).to_pylist()
    if [r["frame"] for r in rows] != sorted(frames):
        raise InputError(f"track {track_id}: the boxes view lost frames during annotation")
    return OrientedBoxes(np.array([[r["cx"], r["cy"], r["cz"]] for r in rows]),
                         np.array([[r["l"], r["w"], r["h"]] for r in rows]),
                         np.array([[r["qw"], r["qx"], r["qy"], r["qz"]] for r in rows]))


RULES = ("confidence", "worst")


def _confidence_order(session: Session, video_id: str, track_id: int, frames: Sequence[int]
                      ) -> list[int]:
    """Indices of ``frames`` by the boxes' confidence, lowest first (a box without one,
    not fitted or fitted before confidences, first of all), ties by frame."""
    known = {r["frame"]: r["confidence"] for r in session.rows(
        "SELECT frame, confidence FROM boxes WHERE video_id = ? AND track_id = ?",
        [video_id, track_id])}
    return sorted(range(len(frames)), key=lambda i: (
        -1.0 if known.get(frames[i]) is None else known[frames[i]], frames[i]))


def simulate_annotator(store: SessionLike, video_id: str, flight_dir: Path, *,
                       truth: ReconstructionTruth, species: dict[int, str],
                       max_keyframes: int | None = None, rule: str = "confidence"
                       ) -> list[TrackEffort]:
    """Annotate every fitted track of the video from the flight's truth, choosing frames
    by ``rule`` (see the module); ``species`` maps a true animal to its species (a track
    takes its first frame's). The store keeps the edits, as a person's would be kept."""
    from wildlift.annotate import service as annotate
    from wildlift.geometry.iou import iou_3d
    from wildlift.session import Session

    if rule not in RULES:
        raise InputError(f"unknown annotator rule {rule!r}; the rules are {', '.join(RULES)}")
    given = as_session(store)
    tracks = _track_frames(given, video_id, flight_dir)
    if not tracks:
        raise InputError(f"video {video_id!r}: no box shows a true animal")
    results = []
    # Held for the whole simulation (each edit then costs its statements), unless the
    # caller holds it already.
    with (contextlib.nullcontext(given) if given.held else Session.hold(given.path)) as session:
        for track_id, pairs in sorted(tracks.items()):
            frames = [f for f, _ in pairs]
            true = [true_boxes_in_recon(flight_dir, f, [k], truth=truth) for f, k in pairs]
            true_boxes = OrientedBoxes(np.concatenate([t.center for t in true]),
                                       np.concatenate([t.dims for t in true]),
                                       np.concatenate([t.quat_wxyz for t in true]))
            limit = len(frames) if max_keyframes is None else max_keyframes
            order = _confidence_order(session, video_id, track_id, frames)
            keyframes: set[int] = set()
            before = None
            looked = 0
            at = 0  # the next place in `order`
            while True:
                now = _current(session, video_id, track_id, frames)
                iou = iou_3d(now, true_boxes)
                ok = acceptable(iou, yaw_error_deg(now.rotation, true_boxes.rotation))
                if before is None:
                    before = int(ok.sum())
                if ok.all() or len(keyframes) >= limit:
                    break
                if rule == "worst":
                    bad = np.nonzero(~ok)[0]
                    worst = int(bad[np.argmin(iou[bad])])
                    looked += 1
                else:
                    if all(frames[i] in keyframes for i in np.nonzero(~ok)[0]):
                        raise InputError(f"track {track_id}: a keyframe set to the true box "
                                         "is still not acceptable")
                    # Look on in confidence order until a frame is wrong (starting over at
                    # the end); `ok` is already what the person would see at each.
                    while True:
                        i = order[at % len(order)]
                        at += 1
                        if frames[i] in keyframes:
                            continue
                        looked += 1
                        if not ok[i]:
                            break
                    worst = i
                if frames[worst] in keyframes:
                    raise InputError(f"track {track_id} frame {frames[worst]}: a keyframe "
                                     "set to the true box is still not acceptable")
                # This frame only: in reconstruction units the true size differs from
                # frame to frame by the reconstruction's own scale, so one size for the
                # whole track would move the other keyframes off their truth.
                annotate.set_box(session, video_id, track_id, frames[worst],
                                 center=true_boxes.center[worst].tolist(),
                                 dims=true_boxes.dims[worst].tolist(),
                                 quat=true_boxes.quat_wxyz[worst].tolist(),
                                 track_wide=False)
                annotate.keyframe(session, video_id, track_id, frames[worst], "full")
                keyframes.add(frames[worst])
            results.append(TrackEffort(int(track_id), species.get(pairs[0][1], "?"),
                                       len(frames), before, len(keyframes),
                                       2 * len(keyframes), int(ok.sum()), rule, looked))
    return results

