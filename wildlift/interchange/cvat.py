"""CVAT for video 1.1 tracks brought in beside ours: parse, match to our detections,
record one `TracksImported`, report where the two disagree (docs/architecture.md §9).

Pure parts over typed arrays: `parse_cvat` (the XML to boxes), `iou_matrix` and
`match_boxes` (per frame, Hungarian on IoU), `compare` (the disagreements and the edits
that would fix them). `import_cvat` is the shell: it reads the video and its detections,
refuses what does not fit, appends the event and returns the `ImportReport`;
`import_report` builds the report again from an import the store holds.

Outside boxes. CVAT writes ``outside="1"`` on the first frame a track is absent from (its
end, or a gap), and its importer reads it so. kabr-tools' writer (``detector2cvat``) sets
``outside="1"`` on the **last** box of each track instead, a box it saw. The two cannot be
told apart by the box itself (kabr's animals stand still for frames, so a repeated box
proves nothing), so the file decides (``outside="auto"``): a file whose ``<meta>`` has a
task or job with ``<labels>`` or ``<mode>`` was written by CVAT (or by `wildlift export
cvat`) and follows CVAT; any other file (kabr's have no ``<meta>``, or one with only
``size``, ``original_size`` and ``source``) follows kabr. Under kabr's rule the last box of
a track is a box even when outside; an outside box with more boxes of its track after it
is an absence under both rules. ``outside="cvat"`` or ``"kabr"`` forces one.

Frames. Their frames are the video's frame numbers; ours are sampled frames, mapped by
each sampled frame's ``source_frame``. A frame the video does not have (at or past its
frame count) refuses the file; a box on a frame we did not sample is counted
(``n_unsampled``) and not matched. Every box that is not outside counts, keyframe or not
(CVAT writes its interpolated boxes too; kabr-tools marks its own as non-keyframes).

Matching. At each sampled frame their boxes and our detections (the mask boxes of the
``detections`` view) are paired by the Hungarian method on IoU (scipy's
``linear_sum_assignment``), pairs under ``min_iou`` (0.5) left unmatched. Our track of a
detection is the one people see now (`wildlift.reads.detection_identities`: after merges
and splits), so the report changes as the tracks are edited while the event stays.
"""

from __future__ import annotations

import dataclasses
import hashlib
import shlex
import xml.etree.ElementTree as ET
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from store import AppendBatch, uuid7
from wildlift import reads
from wildlift.errors import InputError, shown
from wildlift.events import TracksImported, video_stream
from wildlift.session import INBOX_WAIT_S, Session, SessionLike, as_session, default_actor

MANUAL_ATTRIBUTE = "manual"
"""The box attribute `wildlift export cvat` writes: ``true`` where a person set the box."""

OUTSIDE_RULES = ("auto", "cvat", "kabr")
DEFAULT_MIN_IOU = 0.5
MAX_BYTES = 256 * 1024 * 1024
"""Larger files are refused (a season's flight at 30 fps is a few tens of MB)."""


# --- parsing -----------------------------------------------------------------------------


@dataclass(frozen=True)
class CvatTracks:
    """The boxes of a CVAT for video 1.1 file that say an animal is there (M rows, in file
    order), and its tracks."""

    track_ids: list[int]
    """Their tracks, in file order."""
    labels: list[str]
    """Each track's label."""
    frames: np.ndarray
    """(M,) int, the video's frame number of each box."""
    box_tracks: np.ndarray
    """(M,) int, the box's track."""
    boxes: np.ndarray
    """(M, 4) xtl, ytl, xbr, ybr in pixels."""
    original_size: tuple[int, int] | None
    """(width, height) from ``<meta>``, None where it has none."""
    convention: str
    """``cvat`` or ``kabr``: how outside boxes were read."""
    n_outside: int
    """Outside boxes read as absences (not in the rows)."""


def outside_convention(root: ET.Element) -> str:
    """``cvat`` when the file's ``<meta>`` has a task or job with ``labels`` or ``mode``
    (what CVAT writes), else ``kabr``."""
    meta = root.find("meta")
    if meta is None:
        return "kabr"
    for part in (meta.find("task"), meta.find("job"), meta.find("project")):
        if part is not None and (part.find("labels") is not None
                                 or part.find("mode") is not None):
            return "cvat"
    return "kabr"


def _original_size(root: ET.Element, name: str) -> tuple[int, int] | None:
    meta = root.find("meta")
    if meta is None:
        return None
    for where in ("task/original_size", "job/original_size", "original_size"):
        found = meta.find(where)
        if found is not None:
            try:
                return (int("".join(found.find("width").itertext()).strip()),  # type: ignore[union-attr]
                        int("".join(found.find("height").itertext()).strip()))  # type: ignore[union-attr]
            except (AttributeError, ValueError):
                raise InputError(f"{name}: <{where}> needs integer <width> and "
                                 "<height>") from None
    return None


def _int(el: ET.Element, key: str, where: str) -> int:
    value = el.get(key)
    try:
        return int(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{where}: {key}={shown(value)} is not an integer") from None


def _float(el: ET.Element, key: str, where: str) -> float:
    value = el.get(key)
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{where}: {key}={shown(value)} is not a number") from None
    if not np.isfinite(number):
        raise InputError(f"{where}: {key}={shown(value)} is not a finite number")
    return number


def parse_cvat(data: bytes, *, outside: str = "auto", name: str = "the file") -> CvatTracks:
    """The tracks and boxes of CVAT for video 1.1 XML (see the module's docstring for
    outside boxes); anything else is an `InputError` naming ``name``."""
    if outside not in OUTSIDE_RULES:
        raise InputError(f"--outside {shown(outside)}: expected one of "
                         f"{', '.join(OUTSIDE_RULES)}")
    if b"<!DOCTYPE" in data or b"<!ENTITY" in data:
        raise InputError(f"{name}: a document type declaration is not CVAT XML")
    try:
        root = ET.fromstring(data)
    except ET.ParseError as error:
        raise InputError(f"{name}: not well-formed XML ({error})") from None
    if root.tag != "annotations":
        raise InputError(f"{name}: the root element is <{root.tag}>, not <annotations> "
                         "(CVAT for video 1.1)")
    if root.find("image") is not None and root.find("track") is None:
        raise InputError(f"{name}: CVAT for images (<image> elements); export the task "
                         "as CVAT for video 1.1")
    convention = outside_convention(root) if outside == "auto" else outside
    track_ids: list[int] = []
    labels: list[str] = []
    frames: list[int] = []
    owners: list[int] = []
    boxes: list[list[float]] = []
    n_outside = 0
    for number, track in enumerate(root.iterfind("track")):
        where = f"{name}: track #{number + 1}"
        ident = _int(track, "id", where)
        if ident in track_ids:
            raise InputError(f"{name}: track {ident} appears twice")
        label = track.get("label")
        if not label:
            raise InputError(f"{where}: no label")
        track_ids.append(ident)
        labels.append(label)
        rows = []
        for box in track.iterfind("box"):
            at = f"{name}: track {ident}"
            frame = _int(box, "frame", at)
            if frame < 0:
                raise InputError(f"{at}: frame {frame} is negative")
            coords = [_float(box, k, f"{at} frame {frame}") for k in ("xtl", "ytl", "xbr",
                                                                        "ybr")]
            if coords[2] < coords[0] or coords[3] < coords[1]:
                raise InputError(f"{at} frame {frame}: xbr < xtl or ybr < ytl")
            rows.append((frame, box.get("outside", "0") == "1", coords))
        rows.sort(key=lambda r: r[0])
        seen: set[int] = set()
        for k, (frame, is_outside, coords) in enumerate(rows):
            if frame in seen:
                raise InputError(f"{name}: track {ident} has two boxes at frame {frame}")
            seen.add(frame)
            last = k == len(rows) - 1
            if is_outside and not (convention == "kabr" and last):
                n_outside += 1
                continue
            frames.append(frame)
            owners.append(ident)
            boxes.append(coords)
    return CvatTracks(track_ids, labels, np.array(frames, dtype=np.int64),
                      np.array(owners, dtype=np.int64),
                      np.array(boxes, dtype=float).reshape(len(boxes), 4),
                      _original_size(root, name), convention, n_outside)


# --- matching ----------------------------------------------------------------------------


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K, L) IoU of boxes ``a`` (K, 4) and ``b`` (L, 4), x1, y1, x2, y2; 0 where both are
    empty."""
    a = np.asarray(a, dtype=float).reshape(-1, 4)
    b = np.asarray(b, dtype=float).reshape(-1, 4)
    w = np.clip(np.minimum(a[:, None, 2], b[None, :, 2])
                - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    h = np.clip(np.minimum(a[:, None, 3], b[None, :, 3])
                - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = w * h
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def match_boxes(their_frames: np.ndarray, their_boxes: np.ndarray, our_frames: np.ndarray,
                our_boxes: np.ndarray, min_iou: float = DEFAULT_MIN_IOU
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs (their row, our row, IoU), frame by frame, by the Hungarian method on IoU;
    pairs under ``min_iou`` are dropped. Sorted by their row."""
    from scipy.optimize import linear_sum_assignment

    their_frames, our_frames = np.asarray(their_frames), np.asarray(our_frames)
    ti: list[int] = []
    oi: list[int] = []
    ious: list[float] = []
    for frame in np.unique(their_frames):
        t = np.nonzero(their_frames == frame)[0]
        o = np.nonzero(our_frames == frame)[0]
        if not len(o):
            continue
        iou = iou_matrix(their_boxes[t], our_boxes[o])
        rows, cols = linear_sum_assignment(iou, maximize=True)
        for r, c in zip(rows, cols, strict=True):
            if iou[r, c] >= min_iou:
                ti.append(int(t[r]))
                oi.append(int(o[c]))
                ious.append(float(iou[r, c]))
    order = np.argsort(ti, kind="stable")
    return (np.array(ti, dtype=np.int64)[order], np.array(oi, dtype=np.int64)[order],
            np.array(ious, dtype=float)[order])


# --- the report --------------------------------------------------------------------------


@dataclass(frozen=True)
class TheirTrack:
    """One of their tracks against ours."""

    cvat_track_id: int
    label: str
    n_boxes: int
    """Their boxes on our sampled frames."""
    n_matched: int
    ours: dict[int, int]
    """``{our track: their boxes matched to its detections}``, most first."""
    majority: int | None
    """Our track holding most of its matched boxes (None: none matched a tracked one)."""
    unmatched_frames: list[int]
    """Our sampled frames where its box matched no detection of ours."""


@dataclass(frozen=True)
class Switch:
    """Within their track, our track changes from ``from_track`` to ``to_track`` at
    ``frame`` (our sampled frame)."""

    cvat_track_id: int
    frame: int
    from_track: int
    to_track: int


@dataclass(frozen=True)
class Merged:
    """One track of ours holds boxes of several of theirs: ``parts`` is ``[(their track,
    the first of our sampled frames where it is in ours)]`` by frame."""

    track_id: int
    parts: list[tuple[int, int]]


@dataclass(frozen=True)
class ImportReport:
    video_id: str
    import_id: str
    file: str
    sha256: str
    convention: str
    min_iou: float
    n_boxes: int
    """Their boxes on our sampled frames."""
    n_matched: int
    n_unsampled: int
    """Their boxes on frames we did not sample (not matched)."""
    tracks: list[TheirTrack]
    switches: list[Switch]
    merged: list[Merged]
    unmatched_ours: list[tuple[int, int, int]]
    """(frame, det_id, our track) of our tracked detections no box of theirs matched, on
    the sampled frames from their first box to their last; not those of rejected boxes
    (a person said they are no animal)."""
    edits: list[str] = field(default_factory=list)
    """The edit commands that would make our tracks theirs (in order; a split's new id is
    the one the store will give if nothing else is split first)."""
    source_frames: dict[int, int] = field(default_factory=dict)
    """``{sampled frame: video frame}`` for the frames named above."""
    held_by: int | None = None
    """The process holding the store when the import went through its inbox."""
    segment: Path | None = None
    """That inbox segment."""
    ingested: bool = False
    """Whether the holder committed it within `INBOX_WAIT_S`."""

    @property
    def n_unmatched_theirs(self) -> int:
        return sum(len(t.unmatched_frames) for t in self.tracks)

    @property
    def n_disagreements(self) -> int:
        """Identity switches, merged tracks and boxes either side has alone."""
        return (len(self.switches) + len(self.merged) + self.n_unmatched_theirs
                + len(self.unmatched_ours))

    def lines(self) -> list[str]:
        """The report as text, one finding a line."""
        def at(frame: int) -> str:
            source = self.source_frames.get(frame)
            return f"frame {frame}" + (f" (video frame {source})" if source is not None
                                        else "")

        out = [f"import {self.import_id}: {self.file} ({self.convention} outside boxes), "
               f"{self.n_boxes} boxes on sampled frames, {self.n_matched} matched at IoU >= "
               f"{self.min_iou:g}, {self.n_unsampled} on frames not sampled; "
               f"{self.n_disagreements} disagreements"]
        for t in self.tracks:
            ours = ", ".join(f"{k} ({n})" for k, n in t.ours.items()) or "none"
            out.append(f"their track {t.cvat_track_id} ({t.label}): {t.n_matched}/"
                       f"{t.n_boxes} boxes matched; our tracks {ours}; majority "
                       f"{t.majority if t.majority is not None else 'none'}")
            if t.unmatched_frames:
                shown_frames = ", ".join(map(str, t.unmatched_frames[:10]))
                more = ", ..." if len(t.unmatched_frames) > 10 else ""
                out.append(f"  no detection of ours for its boxes at frames "
                           f"{shown_frames}{more}")
        for s in self.switches:
            out.append(f"identity switch in their track {s.cvat_track_id} at {at(s.frame)}: "
                       f"our track {s.from_track} -> {s.to_track}")
        for m in self.merged:
            parts = ", ".join(f"{c} from {at(f)}" for c, f in m.parts)
            out.append(f"our track {m.track_id} holds their tracks {parts}")
        if self.unmatched_ours:
            listed = ", ".join(f"{f}/{d} (track {t})" for f, d, t in self.unmatched_ours[:10])
            more = ", ..." if len(self.unmatched_ours) > 10 else ""
            out.append(f"{len(self.unmatched_ours)} tracked detections of ours with no box of "
                       f"theirs (frame/det_id): {listed}{more}")
        for command in self.edits:
            out.append(f"fix: {command}")
        if self.segment is not None:
            out.append(f"the store is held by process {self.held_by}: the import "
                       + ("was applied by it" if self.ingested else
                          f"waits in {self.segment} until it takes its inbox"))
        return out


def compare(*, video_id: str, cvat_track_ids: list[int], labels: list[str],
            frames: np.ndarray, box_tracks: np.ndarray, matched_det: list[int | None],
            identities: dict[tuple[int, int], int], detections: list[tuple[int, int]],
            spans: dict[int, tuple[int, int]], next_track_id: int,
            store: Path | None = None
            ) -> tuple[list[TheirTrack], list[Switch], list[Merged],
                       list[tuple[int, int, int]], list[str]]:
    """Where their tracks and ours disagree.

    ``frames`` and ``box_tracks`` are their boxes on our sampled frames (N rows),
    ``matched_det`` the det_id each matched (None: none); ``identities`` our track of each
    tracked detection ``(frame, det_id)``; ``detections`` every detection of ours on the
    compared frames; ``spans`` our tracks' first and last frames (the ``boxes`` view);
    ``next_track_id`` the id the store gives the next split; ``store`` the folder the
    fixing edits name (``--store``; left out for None). Returns their tracks, the
    switches, the merged tracks, our unmatched detections and the fixing edits."""
    frames = np.asarray(frames, dtype=np.int64)
    box_tracks = np.asarray(box_tracks, dtype=np.int64)
    ours_of: list[int | None] = [
        None if d is None else identities.get((int(frames[i]), int(d)))
        for i, d in enumerate(matched_det)]
    tracks: list[TheirTrack] = []
    switches: list[Switch] = []
    held: dict[int, dict[int, int]] = {}  # our track -> {their track: first frame}
    for ident, label in zip(cvat_track_ids, labels, strict=True):
        rows = sorted(np.nonzero(box_tracks == ident)[0], key=lambda i: int(frames[i]))
        counts: Counter[int] = Counter()
        unmatched = []
        previous: int | None = None
        n_matched = 0
        for i in rows:
            frame = int(frames[i])
            if matched_det[i] is None:
                unmatched.append(frame)
                continue
            n_matched += 1
            mine = ours_of[i]
            if mine is None:
                continue
            counts[mine] += 1
            held.setdefault(mine, {}).setdefault(ident, frame)
            if previous is not None and mine != previous:
                switches.append(Switch(ident, frame, previous, mine))
            previous = mine
        ordered = dict(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))
        majority = next(iter(ordered), None)
        tracks.append(TheirTrack(ident, label, len(rows), n_matched, ordered, majority,
                                 unmatched))
    merged = [Merged(track, sorted(parts.items(), key=lambda kv: (kv[1], kv[0])))
              for track, parts in sorted(held.items()) if len(parts) > 1]
    matched_keys = {(int(frames[i]), int(d)) for i, d in enumerate(matched_det)
                    if d is not None}
    # A detection in none of our tracks (dropped, untracked) that they have no box for is
    # no disagreement: neither side calls it an animal to follow.
    unmatched_ours = [(f, d, identities[f, d]) for f, d in sorted(detections)
                      if (f, d) not in matched_keys and (f, d) in identities]
    edits = _fixes(video_id, switches, merged, spans, next_track_id, store)
    return tracks, switches, merged, unmatched_ours, edits


def _fixes(video_id: str, switches: list[Switch], merged: list[Merged],
           spans: dict[int, tuple[int, int]], next_track_id: int,
           store: Path | None) -> list[str]:
    """Edits that give each of their tracks one track of ours: at a switch from A to B at
    frame f, A keeps the frames before f and takes B's from f on (a merge alone where B
    begins after A ends); a track of ours that holds several of theirs is split where each
    later one begins."""
    commands: list[str] = []
    splits: dict[tuple[int, int], int] = {}  # (track, frame) -> the new id
    new_id = next_track_id
    # Commands a person copies: they must edit the store the import went to.
    where = "" if store is None else f"--store {shlex.quote(str(store))} "

    def split(track: int, frame: int) -> int:
        nonlocal new_id
        if (track, frame) not in splits:
            splits[track, frame] = new_id
            commands.append(f"wildlift edit split {where}{video_id} {track} {frame}")
            new_id += 1
        return splits[track, frame]

    def merge(kept: int, other: int) -> None:
        command = f"wildlift edit merge {where}{video_id} {kept} {other}"
        if command not in commands:
            commands.append(command)

    for s in switches:
        a, b, f = s.from_track, s.to_track, s.frame
        first_a, last_a = spans.get(a, (f, f - 1))
        first_b, _ = spans.get(b, (f, f))
        if last_a < f and first_b >= f:
            merge(a, b)
            continue
        if last_a >= f:
            split(a, f)
        later = split(b, f) if first_b < f else b
        merge(a, later)
    for m in merged:
        for _, frame in m.parts[1:]:
            if not any(s.frame == frame and m.track_id in (s.from_track, s.to_track)
                       for s in switches):
                split(m.track_id, frame)
    return commands


# --- the shell ---------------------------------------------------------------------------


def _read(file: Path) -> bytes:
    try:
        size = file.stat().st_size
        if size > MAX_BYTES:
            raise InputError(f"{file}: {size:,} bytes, more than the {MAX_BYTES:,} a CVAT "
                             "file may have here")
        return file.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{file}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{file}: is a folder, not a CVAT XML file") from None
    except OSError as error:
        raise InputError(f"{file}: cannot read ({error.strerror})") from None


def import_cvat(store: SessionLike, video_id: str, file: Path, *,
                min_iou: float = DEFAULT_MIN_IOU, outside: str = "auto",
                actor: str | None = None) -> ImportReport:
    """Import ``file`` (CVAT for video 1.1) as their tracks of ``video_id``: one
    `TracksImported` on the video's stream, and the report of where they and ours
    disagree. Refused, with nothing written: a file that cannot be read or is not CVAT
    XML, an ``original_size`` other than the video's, a box wholly outside the video's
    frames (a file for another size: kabr-tools' have no ``original_size``), a frame the
    video does not have, a video not in the store or without detections."""
    file = Path(file)
    if not 0 < min_iou <= 1:
        raise InputError(f"--min-iou {min_iou:g}: expected a number in (0, 1]")
    data = _read(file)
    parsed = parse_cvat(data, outside=outside, name=str(file))
    session = as_session(store)
    with session.operation():
        return _import(session, video_id, file, data, parsed, min_iou, actor)


def _import(session: Session, video_id: str, file: Path, data: bytes, parsed: CvatTracks,
            min_iou: float, actor: str | None) -> ImportReport:
    with session.reading():
        record = reads.video(session, video_id, need_file=False)
        n_frames = record.n_frames
        if parsed.original_size is not None and parsed.original_size != (record.width,
                                                                          record.height):
            w, h = parsed.original_size
            raise InputError(f"{file}: original_size {w}x{h} is not the size of "
                             f"{video_id!r} ({record.width}x{record.height}); nothing was "
                             "imported")
        b = parsed.boxes
        off = (b[:, 0] >= record.width) | (b[:, 1] >= record.height) | (b[:, 2] <= 0) | (
            b[:, 3] <= 0)
        if off.any():
            i = int(np.argmax(off))
            raise InputError(
                f"{file}: {int(off.sum())} boxes lie wholly outside the {record.width}x"
                f"{record.height} frames of {video_id!r} (the first at frame "
                f"{int(parsed.frames[i])}: {b[i, 0]:g},{b[i, 1]:g}-{b[i, 2]:g},{b[i, 3]:g}); "
                "is the file for another video or size? Nothing was imported")
        if len(parsed.frames) and n_frames and int(parsed.frames.max()) >= n_frames:
            raise InputError(f"{file}: frame {int(parsed.frames.max())} is past the end of "
                             f"{video_id!r} ({n_frames} frames); nothing was imported")
        segment = reads.latest_run(session, video_id, "segment")
        if segment is None:
            raise InputError(f"{video_id!r} has no detections to match; run `wildlift "
                             "segment` first")
        sampled = {f.source_frame: f.frame for f in record.frames}
        ours = session.rows("SELECT frame, det_id, x1, y1, x2, y2 FROM detections "
                            "WHERE video_id = ? ORDER BY frame, det_id", [video_id])
    on_sampled = np.array([int(f) in sampled for f in parsed.frames], dtype=bool)
    frames = np.array([sampled[int(f)] for f in parsed.frames[on_sampled]], dtype=np.int64)
    box_tracks = parsed.box_tracks[on_sampled]
    boxes = parsed.boxes[on_sampled]
    our_frames = np.array([r["frame"] for r in ours], dtype=np.int64)
    our_boxes = np.array([[r["x1"], r["y1"], r["x2"], r["y2"]] for r in ours],
                         dtype=float).reshape(len(ours), 4)
    ti, oi, iou = match_boxes(frames, boxes, our_frames, our_boxes, min_iou)
    matches = [{"frame": int(frames[t]), "det_id": int(ours[o]["det_id"]),
                "cvat_track_id": int(box_tracks[t]), "iou": round(float(x), 6)}
               for t, o, x in zip(ti, oi, iou, strict=True)]
    matched = set(ti.tolist())
    track_rows = []
    for ident, label in zip(parsed.track_ids, parsed.labels, strict=True):
        mine = np.nonzero(box_tracks == ident)[0]
        unmatched = sorted({int(frames[i]) for i in mine if int(i) not in matched})
        track_rows.append({"cvat_track_id": ident, "label": label, "n_boxes": len(mine),
                           "n_unmatched": len(unmatched), "unmatched_frames": unmatched})
    event = TracksImported(
        video_id=video_id, import_id=str(uuid7()), file=file.name,
        sha256=hashlib.sha256(data).hexdigest(), format="cvat-video-1.1",
        convention=parsed.convention, min_iou=float(min_iou), seg_run_id=segment.run_id,
        first_frame=int(frames.min()) if len(frames) else None,
        last_frame=int(frames.max()) if len(frames) else None,
        n_unsampled=int((~on_sampled).sum()), n_outside=parsed.n_outside,
        tracks=track_rows, matches=matches)
    outcome = session.append([AppendBatch(stream_id=video_stream(video_id), events=[
        event.to_new_event(actor=actor or default_actor())])], wait_s=INBOX_WAIT_S)
    return dataclasses.replace(report_of(session, event), held_by=outcome.held_by,
                               segment=outcome.segment, ingested=outcome.ingested)


def report_of(store: SessionLike, event: TracksImported) -> ImportReport:
    """The `ImportReport` of an import against our tracks as they are now."""
    session = as_session(store)
    video_id = event.video_id
    with session.reading():
        identities = reads.detection_identities(session, video_id)
        first, last = event.first_frame, event.last_frame
        detections = ([] if first is None else [
            (r["frame"], r["det_id"]) for r in session.rows(
                "SELECT frame, det_id FROM detections d WHERE video_id = ? AND frame "
                "BETWEEN ? AND ? AND seg_run_id = ? AND NOT EXISTS (SELECT 1 FROM boxes b "
                "WHERE b.video_id = d.video_id AND b.frame = d.frame AND b.det_track_id = "
                "d.track_id AND b.reviewed = 'rejected')",
                [video_id, first, last, event.seg_run_id])])
        spans = {r["track_id"]: (r["first"], r["last"]) for r in session.rows(
            "SELECT track_id, min(frame) AS first, max(frame) AS last FROM boxes "
            "WHERE video_id = ? GROUP BY track_id", [video_id])}
        top = session.rows(
            "SELECT greatest((SELECT max(track_id) FROM track_lineage WHERE video_id = ?), "
            "(SELECT max(track_id) FROM tracklets WHERE video_id = ?)) AS top",
            [video_id, video_id])[0]["top"]
        record = reads.video(session, video_id, need_file=False)
    source_frames = {f.frame: f.source_frame for f in record.frames}
    rows: list[tuple[int, int, int | None]] = []
    for m in event.matches:
        rows.append((m["frame"], m["cvat_track_id"], m["det_id"]))
    for t in event.tracks:
        rows += [(f, t["cvat_track_id"], None) for f in t["unmatched_frames"]]
    tracks, switches, merged, unmatched_ours, edits = compare(
        video_id=video_id, cvat_track_ids=[t["cvat_track_id"] for t in event.tracks],
        labels=[t["label"] for t in event.tracks],
        frames=np.array([r[0] for r in rows], dtype=np.int64),
        box_tracks=np.array([r[1] for r in rows], dtype=np.int64),
        matched_det=[r[2] for r in rows], identities=identities, detections=detections,
        spans=spans, next_track_id=int(top or 0) + 1, store=session.path)
    # Their boxes on sampled frames: every match and every unmatched one.
    return ImportReport(
        video_id=video_id, import_id=event.import_id, file=event.file, sha256=event.sha256,
        convention=event.convention, min_iou=event.min_iou,
        n_boxes=sum(t["n_boxes"] for t in event.tracks), n_matched=len(event.matches),
        n_unsampled=event.n_unsampled, tracks=tracks, switches=switches, merged=merged,
        unmatched_ours=unmatched_ours, edits=edits, source_frames=source_frames)


def import_report(store: SessionLike, video_id: str, import_id: str | None = None
                  ) -> ImportReport:
    """The report of an import the store holds (the video's latest without ``import_id``),
    against our tracks as they are now."""
    session = as_session(store)
    with session.reading() as opened:
        table = opened.read_arrow(stream_id=video_stream(video_id))
    found: list[dict[str, Any]] = []
    for event_type, payload in zip(table.column("event_type").to_pylist(),
                                   table.column("payload").to_pylist(), strict=True):
        if event_type == TracksImported.EVENT_TYPE:
            p = orjson.loads(payload)
            if import_id is None or p["import_id"] == import_id:
                found.append(p)
    if not found:
        what = f"import {import_id!r}" if import_id else "a CVAT import"
        raise InputError(f"{video_id!r} has no {what}; run `wildlift import cvat` first")
    return report_of(session, TracksImported(**found[-1]))
