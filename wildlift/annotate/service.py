"""The I/O shell of WildLIFT-A: fitting a video's tracks, and the edit commands.

Edits append to the track's stream (``track:<video>:<track>``) with the version the
editor saw (``expected_version``; None means "the current one"), so two people editing
one track cannot overwrite each other silently, and two tracks never conflict.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from store import AppendBatch, ArtifactStore, uuid7
from wildlift.annotate.faces import complete_labels
from wildlift.annotate.fit import Box, apply_heading, fit_obb, propose_heading, up_world
from wildlift.annotate.ground import nearby, snap_percentile, snap_ransac, snap_track
from wildlift.annotate.proportions import apply_proportions, species_ratios
from wildlift.errors import InputError
from wildlift.events import (
    BoxesFitted,
    BoxReviewed,
    BoxSet,
    DomainEvent,
    FacesLabelled,
    FittingRan,
    KeyframeSet,
    TracksMerged,
    TrackSplit,
    track_stream,
)
from wildlift.geometry import matrix_to_quat, quat_normalize
from wildlift.rt.lift import LiftConfig, lift
from wildlift.rt.service import _append, _load, _read, _reconstructions, load_video
from wildlift.service import default_actor, open_store

AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
DEPTH_MEDIAN = 5
"""Default window of the masked depth median the fit lifts with (BENCHMARKS.md, annotate)."""


@dataclasses.dataclass(frozen=True)
class FitResult:
    video_id: str
    run_id: str
    n_tracks: int
    n_boxes: int
    n_skipped: int
    up: str


def fit_video(store_path: Path, video_id: str, *, trim: float = 0.02,
              depth_median: int = DEPTH_MEDIAN) -> FitResult:
    """Fit an oriented box to every tracked cluster of the video (re-lifted from the
    stored reconstruction and masks with the tracking run's settings), vertical from the
    gimbal when the frames have telemetry, heading proposed from the track's motion. The
    lift adds a masked depth median of ``depth_median`` pixels (`LiftConfig`; 0 = off)."""
    record = load_video(store_path, video_id)
    _, recon_rows, layout = _reconstructions(store_path, video_id, record)
    runs = _read(store_path, "SELECT run_id, settings FROM rt_runs WHERE video_id = ? AND "
                 "stage = 'track' ORDER BY global_position DESC LIMIT 1", [video_id]).to_pylist()
    if not runs:
        raise InputError(f"video {video_id!r} has no tracks; run `wildlift track` first")
    track_run = runs[0]["run_id"]
    lift_config = dataclasses.replace(LiftConfig(**json.loads(runs[0]["settings"])["lift"]),
                                      depth_median=depth_median)
    detections = _read(store_path, "SELECT frame, det_id, track_id, rle FROM detections WHERE "
                       "video_id = ? AND track_id IS NOT NULL ORDER BY frame, det_id",
                       [video_id]).to_pylist()
    gimbal = {r["frame"]: (r["gimbal_pitch"], r["gimbal_roll"]) for r in _read(
        store_path, "SELECT frame, gimbal_pitch, gimbal_roll FROM frames WHERE video_id = ?",
        [video_id]).to_pylist()}
    use_gimbal = all(p is not None for p, _ in gimbal.values())
    artifacts = ArtifactStore(store_path / "artifacts")
    size = [record.height, record.width]
    by_frame: dict[int, list[dict[str, Any]]] = {}
    for d in detections:
        by_frame.setdefault(d["frame"], []).append(d)
    fitted: dict[int, list[tuple[int, Any, int, np.ndarray]]] = {}
    skipped = 0
    for frame, dets in sorted(by_frame.items()):
        recon = _load(artifacts, recon_rows[frame], layout)
        up = None
        if use_gimbal:
            pitch, roll = gimbal[frame]
            up = up_world(recon.cam2world, pitch, roll or 0.0)
        clusters = lift(recon, [{"size": size, "counts": d["rle"]} for d in dets], lift_config)
        for d, cluster in zip(dets, clusters, strict=True):
            if cluster.dropped is not None or cluster.n_points < 4:
                skipped += 1
                continue
            try:
                box = fit_obb(cluster.points_world, up, trim=trim)
            except InputError:
                skipped += 1
                continue
            fitted.setdefault(d["track_id"], []).append(
                (frame, box, cluster.n_points, up if up is not None else box.up))
    run_id = str(uuid7())
    events: list[DomainEvent] = []
    n_boxes = 0
    for track_id, rows in sorted(fitted.items()):
        frames = np.array([r[0] for r in rows])
        rotations = np.array([r[1].rotation for r in rows])
        signs, confidence = propose_heading(
            np.array([r[1].center for r in rows]), rotations[:, :, 0],
            np.array([r[3] for r in rows]), frames=frames)
        rotations = apply_heading(rotations, signs)
        boxes = [{"frame": int(f), "center": [float(v) for v in r[1].center],
                  "dims": [float(v) for v in r[1].dims],
                  "quat": [float(v) for v in matrix_to_quat(R)],
                  "heading_confidence": float(c), "n_points": int(r[2])}
                 for f, r, R, c in zip(frames, rows, rotations, confidence, strict=True)]
        n_boxes += len(boxes)
        events.append(BoxesFitted(video_id=video_id, run_id=run_id, track_run_id=track_run,
                                  track_id=int(track_id), up="gimbal" if use_gimbal else "none",
                                  boxes=boxes))
    events.append(FittingRan(video_id=video_id, run_id=run_id, track_run_id=track_run,
                             settings={"trim": trim, "lift": dataclasses.asdict(lift_config)},
                             n_tracks=len(fitted), n_boxes=n_boxes))
    _append(store_path, video_id, events, "fit", run_id)
    return FitResult(video_id, run_id, len(fitted), n_boxes, skipped,
                     "gimbal" if use_gimbal else "none")


# --- edits -------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class EditResult:
    stream_id: str
    version: int
    """The track stream's version after the edit (pass it with the next one)."""


def _box(store_path: Path, video_id: str, track_id: int, frame: int, *,
         nearest: bool = False) -> dict[str, Any]:
    """The effective box of the track at ``frame``; with ``nearest``, the box of the
    nearest frame that has one (to start a box in a gap of the track)."""
    order = "abs(frame - ?)" if nearest else "frame"
    condition = "TRUE" if nearest else "frame = ?"
    rows = _read(store_path, f"SELECT * FROM boxes WHERE video_id = ? AND track_id = ? AND "
                 f"{condition} ORDER BY {order} LIMIT 1", [video_id, track_id, frame]
                 ).to_pylist()
    if rows:
        return rows[0]
    known = _read(store_path, "SELECT count(*) AS n FROM boxes WHERE video_id = ? AND "
                  "track_id = ?", [video_id, track_id]).to_pylist()[0]["n"]
    if not known:
        raise InputError(f"video {video_id!r} has no boxes for track {track_id}; run "
                         "`wildlift fit` first or check the track")
    raise InputError(f"track {track_id} of {video_id!r} has no box at frame {frame}")


def _edit(store_path: Path, video_id: str, track_id: int, event: DomainEvent,
          expected_version: int | None) -> EditResult:
    stream = track_stream(video_id, track_id)
    store = open_store(store_path)
    with store:
        result = store.append_batches([AppendBatch(
            stream_id=stream, events=[event.to_new_event(actor=default_actor())],
            expected_version=expected_version)])[0]
    return EditResult(stream, result.stream_version)


def set_box(store_path: Path, video_id: str, track_id: int, frame: int, *,
            center: Sequence[float] | None = None, dims: Sequence[float] | None = None,
            quat: Sequence[float] | None = None, expected_version: int | None = None,
            source: str = "edited") -> EditResult:
    """Set any of the box's centre, dims and rotation (wxyz) at a frame (6-DOF); in a gap
    of the track, what is not given comes from the nearest box."""
    box = _box(store_path, video_id, track_id, frame, nearest=True)
    if box["frame"] != frame:
        known = _read(store_path, "SELECT count(*) AS n FROM frames WHERE video_id = ? AND "
                      "frame = ?", [video_id, frame]).to_pylist()[0]["n"]
        if not known:
            raise InputError(f"video {video_id!r} has no frame {frame}")
    c = list(center) if center is not None else [box["cx"], box["cy"], box["cz"]]
    d = list(dims) if dims is not None else [box["l"], box["w"], box["h"]]
    if quat is not None:
        q = quat_normalize(np.asarray(quat, dtype=float)).tolist()
    else:
        q = [box["qw"], box["qx"], box["qy"], box["qz"]]
    if len(c) != 3 or len(d) != 3 or len(q) != 4:
        raise InputError("--center and --dims take 3 numbers, --quat 4 (w,x,y,z)")
    if min(d) <= 0:
        raise InputError(f"box dims must be positive, got {d}")
    return _edit(store_path, video_id, track_id,
                 BoxSet(video_id=video_id, track_id=track_id, frame=frame, center=c, dims=d,
                        quat=q, source=source), expected_version)


def keyframe(store_path: Path, video_id: str, track_id: int, frame: int, mode: str, *,
             expected_version: int | None = None) -> EditResult:
    """Mark (``full``, ``semantic``) or unmark (``none``) a keyframe."""
    if mode not in ("full", "semantic", "none"):
        raise InputError(f"keyframe mode must be full, semantic or none, got {mode!r}")
    _box(store_path, video_id, track_id, frame)
    return _edit(store_path, video_id, track_id,
                 KeyframeSet(video_id=video_id, track_id=track_id, frame=frame, mode=mode),
                 expected_version)


def label_faces(store_path: Path, video_id: str, track_id: int, frame: int, *, front: str,
                top: str, left: str, expected_version: int | None = None) -> EditResult:
    """Say which of the frame's box axes are the front, top and left faces; back, bottom
    and right follow as the opposite ones."""
    complete_labels(front, top, left)  # refuses an impossible labelling before writing
    _box(store_path, video_id, track_id, frame)
    return _edit(store_path, video_id, track_id,
                 FacesLabelled(video_id=video_id, track_id=track_id, frame=frame, front=front,
                               top=top, left=left), expected_version)


def review(store_path: Path, video_id: str, track_id: int, frame: int, verdict: str, *,
           expected_version: int | None = None) -> EditResult:
    """Accept a box as it is, or reject it (not an animal)."""
    if verdict not in ("accepted", "rejected"):
        raise InputError(f"verdict must be accepted or rejected, got {verdict!r}")
    _box(store_path, video_id, track_id, frame)
    return _edit(store_path, video_id, track_id,
                 BoxReviewed(video_id=video_id, track_id=track_id, frame=frame,
                             verdict=verdict), expected_version)


def history(store_path: Path, *, video_id: str | None = None, track_id: int | None = None,
            frame: int | None = None, as_of: str | None = None) -> list[dict[str, Any]]:
    """Every event that touched a box, oldest first, optionally as of an earlier point."""
    from wildlift.service import open_for_reading, parse_as_of

    where, params = [], []
    for column, value in (("video_id", video_id), ("track_id", track_id), ("frame", frame)):
        if value is not None:
            where.append(f"{column} = ?")
            params.append(value)
    sql = ("SELECT video_id, track_id, frame, global_position, actor, event_type, before, "
           "after, recorded_at FROM history" + (" WHERE " + " AND ".join(where) if where
                                                else "") + " ORDER BY global_position")
    with open_for_reading(store_path) as store:
        return store.query(sql, params, **parse_as_of(as_of)).to_pylist()


# --- tools that compute a box, then set it -------------------------------------------------


def _box_value(row: dict[str, Any]) -> Box:
    return Box.from_quat([row["cx"], row["cy"], row["cz"]], [row["l"], row["w"], row["h"]],
                         [row["qw"], row["qx"], row["qy"], row["qz"]])


def _frame_points(store_path: Path, video_id: str, track_id: int, frame: int
                  ) -> tuple[np.ndarray, np.ndarray | None]:
    """The frame's whole pointmap (M, 3) and the track's own lifted points (N, 3) there
    (None when the track has no detection at the frame)."""
    record = load_video(store_path, video_id)
    _, recon_rows, layout = _reconstructions(store_path, video_id, record)
    if frame not in recon_rows:
        raise InputError(f"video {video_id!r} has no frame {frame}")
    recon = _load(ArtifactStore(store_path / "artifacts"), recon_rows[frame], layout)
    scene = recon.points_world().reshape(-1, 3)
    scene = scene[np.isfinite(scene).all(axis=1)]
    det = _read(store_path, "SELECT rle FROM detections WHERE video_id = ? AND frame = ? AND "
                "track_id = ?", [video_id, frame, track_id]).to_pylist()
    if not det:
        return scene, None
    cluster = lift(recon, [{"size": [record.height, record.width], "counts": det[0]["rle"]}],
                   LiftConfig())[0]
    return scene, cluster.points_world if cluster.dropped is None else None


def snap_ground(store_path: Path, video_id: str, track_id: int, frame: int, method: str, *,
                expected_version: int | None = None) -> EditResult:
    """Stand the box on the ground: ``ransac`` (a plane through nearby scene points),
    ``percentile`` (the low percentile of nearby points) or ``track`` (the animal's own
    lowest points, its feet)."""
    box = _box_value(_box(store_path, video_id, track_id, frame))
    scene, animal = _frame_points(store_path, video_id, track_id, frame)
    if method == "track":
        if animal is None:
            raise InputError(f"track {track_id} has no lifted points at frame {frame}")
        center = snap_track(box, animal)
    elif method in ("ransac", "percentile"):
        around = scene[nearby(scene, box)]
        if animal is not None:
            # The animal's own points are not ground.
            around = around[~box_contains(box, around)]
        center = snap_ransac(box, around) if method == "ransac" else snap_percentile(box, around)
    else:
        raise InputError(f"snapping method must be ransac, percentile or track, got {method!r}")
    return set_box(store_path, video_id, track_id, frame, center=[float(v) for v in center],
                   expected_version=expected_version, source="snapped")


def box_contains(box: Box, points_world: np.ndarray) -> np.ndarray:
    """(M,) whether each point lies in ``box``."""
    local = (points_world - box.center) @ box.rotation
    return (np.abs(local) <= box.dims / 2).all(axis=1)


def proportions(store_path: Path, video_id: str, track_id: int, frame: int, *,
                species: str | None = None, expected_version: int | None = None
                ) -> EditResult:
    """Give the box the species' l : w : h ratios, keeping its scale (see
    `apply_proportions`); the species defaults to the track's class."""
    box = _box(store_path, video_id, track_id, frame)
    if species is None:
        rows = _read(store_path, "SELECT class FROM tracklets WHERE video_id = ? AND "
                     "track_id = ?", [video_id, track_id]).to_pylist()
        species = rows[0]["class"] if rows and rows[0]["class"] else "generic"
    dims = apply_proportions(np.array([box["l"], box["w"], box["h"]]), species_ratios(species))
    return set_box(store_path, video_id, track_id, frame, dims=[float(v) for v in dims],
                   expected_version=expected_version, source="proportions")


def copy_box(store_path: Path, video_id: str, track_id: int, frame: int, direction: str, *,
             expected_version: int | None = None) -> EditResult:
    """Copy the box of the previous or next frame that has one onto ``frame``."""
    if direction not in ("prev", "next"):
        raise InputError(f"--from must be prev or next, got {direction!r}")
    op, order = ("<", "DESC") if direction == "prev" else (">", "ASC")
    rows = _read(store_path, f"SELECT * FROM boxes WHERE video_id = ? AND track_id = ? AND "
                 f"frame {op} ? ORDER BY frame {order} LIMIT 1",
                 [video_id, track_id, frame]).to_pylist()
    if not rows:
        raise InputError(f"track {track_id} has no box before/after frame {frame} "
                         f"({direction})")
    r = rows[0]
    return set_box(store_path, video_id, track_id, frame, center=[r["cx"], r["cy"], r["cz"]],
                   dims=[r["l"], r["w"], r["h"]], quat=[r["qw"], r["qx"], r["qy"], r["qz"]],
                   expected_version=expected_version, source="copied")


def propagate(store_path: Path, video_id: str, track_id: int, from_frame: int, *,
              expected_version: int | None = None) -> EditResult:
    """Give every frame of the track the dims and orientation of ``from_frame``'s box,
    keeping each frame's centre: one atomic batch of edits."""
    source = _box(store_path, video_id, track_id, from_frame)
    rows = _read(store_path, "SELECT frame, cx, cy, cz FROM boxes WHERE video_id = ? AND "
                 "track_id = ? ORDER BY frame", [video_id, track_id]).to_pylist()
    dims = [source["l"], source["w"], source["h"]]
    quat = [source["qw"], source["qx"], source["qy"], source["qz"]]
    events = [BoxSet(video_id=video_id, track_id=track_id, frame=r["frame"],
                     center=[r["cx"], r["cy"], r["cz"]], dims=dims, quat=quat,
                     source="propagated") for r in rows]
    stream = track_stream(video_id, track_id)
    with open_store(store_path) as store:
        result = store.append_batches([AppendBatch(
            stream_id=stream, events=[e.to_new_event(actor=default_actor()) for e in events],
            expected_version=expected_version)])[0]
    return EditResult(stream, result.stream_version)


def _tracks(store_path: Path, video_id: str) -> set[int]:
    return {r["track_id"] for r in _read(store_path, "SELECT DISTINCT track_id FROM boxes "
                                         "WHERE video_id = ?", [video_id]).to_pylist()}


def merge(store_path: Path, video_id: str, track_id: int, other_track_id: int, *,
          expected_version: int | None = None) -> EditResult:
    """Join ``other_track_id`` into ``track_id`` (where both have a frame, the first's
    box and labels stay)."""
    tracks = _tracks(store_path, video_id)
    for t in (track_id, other_track_id):
        if t not in tracks:
            raise InputError(f"video {video_id!r} has no boxes for track {t}")
    if track_id == other_track_id:
        raise InputError("a track cannot be merged with itself")
    return _edit(store_path, video_id, track_id,
                 TracksMerged(video_id=video_id, track_id=track_id,
                              merged_track_id=other_track_id), expected_version)


def split(store_path: Path, video_id: str, track_id: int, frame: int, *,
          expected_version: int | None = None) -> EditResult:
    """From ``frame`` on, the track is a new animal with a new track id."""
    tracks = _tracks(store_path, video_id)
    rows = _read(store_path, "SELECT min(frame) AS first FROM boxes WHERE video_id = ? AND "
                 "track_id = ?", [video_id, track_id]).to_pylist()
    if track_id not in tracks:
        raise InputError(f"video {video_id!r} has no boxes for track {track_id}")
    if frame <= rows[0]["first"]:
        raise InputError(f"track {track_id} starts at frame {rows[0]['first']}; split after it")
    # A fresh id, above every id the video's tracks ever had.
    used = _read(store_path, "SELECT max(t) AS t FROM (SELECT max(track_id) AS t FROM "
                 "track_ids WHERE video_id = ? UNION ALL SELECT max(track_id) FROM tracklets "
                 "WHERE video_id = ?)", [video_id] * 2).to_pylist()[0]["t"]
    return _edit(store_path, video_id, track_id,
                 TrackSplit(video_id=video_id, track_id=track_id, frame=frame,
                            new_track_id=int(used) + 1), expected_version)
