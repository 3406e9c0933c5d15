"""The I/O shell of WildLIFT-A: fitting a video's tracks, and the edit commands.

Edits append to the track's stream (``track:<video>:<track>``) with the version the
editor saw (``expected_version``; None means "the current one"), so two people editing
one track cannot overwrite each other silently, and two tracks never conflict.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, cast

import numpy as np

from store import AppendBatch, Store, uuid7
from wildlift.annotate.effective import merge_changes, plan_merge
from wildlift.annotate.faces import complete_labels
from wildlift.errors import InputError, number_ranges
from wildlift.events import (
    BoxesFitted,
    BoxReviewed,
    BoxSet,
    DomainEvent,
    FacesLabelled,
    FittingRan,
    KeyframeSet,
    NoteAdded,
    TrackDimsSet,
    TracksMerged,
    TrackSplit,
    track_stream,
    video_stream,
)
from wildlift.geometry import quat_normalize
from wildlift.service import parse_as_of
from wildlift.session import INBOX_WAIT_S, Session, SessionLike, as_session, default_actor
from wildlift.views.annotate import box_frames, store_reads, track_state

if TYPE_CHECKING:
    from wildlift import reads
    from wildlift.annotate.fit import Box, ClusterFit
    from wildlift.annotate.scale import MetricScale
    from wildlift.annotate.track_fit import FitSettings
    from wildlift.rt.lift import LiftConfig
    from wildlift.rt.types import Reconstruction

# The fitting and the tools that read points import the lift, the reads and the fit in
# their bodies: an edit from the command line loads none of them (docs/architecture.md
# §1.3, `cli/`).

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
    warnings: tuple[str, ...] = ()
    """What the user should know (one line each)."""
    scale: MetricScale | None = None
    """Metres per reconstruction unit from the telemetry (None without)."""


def fit_video(store: SessionLike, video_id: str, *, fit: FitSettings | None = None,
              depth_median: int = DEPTH_MEDIAN) -> FitResult:
    """Fit an oriented box to every tracked cluster of the video (re-lifted from the
    stored reconstruction and masks with the tracking run's settings), one track at a
    time (`fit_track`, options ``fit``; default `FitSettings()`): vertical from the gimbal
    when the frames have telemetry, one size per track, the heading from the track's
    motion. The lift adds a masked depth median of ``depth_median`` pixels (`LiftConfig`;
    0 = off)."""
    from wildlift import reads
    from wildlift.annotate.track_fit import FitSettings, fit_track
    from wildlift.rt.lift import LiftConfig
    from wildlift.rt.service import append_run

    settings = fit or FitSettings()
    session = as_session(store)
    with session.reading():
        given = fit_input(session, video_id)
        classes = reads.track_classes(session, video_id)
        warnings = _edited_on_another_run(session, video_id, given.track_run.run_id)
    track_run = given.track_run
    lift_config = dataclasses.replace(LiftConfig(**track_run.settings["lift"]),
                                      depth_median=depth_median)
    clusters, scale = lift_tracks(given, lift_config, ground=settings.ground_range > 0)
    run_id = str(uuid7())
    events: list[DomainEvent] = []
    n_boxes = 0
    for track_id, rows in sorted(clusters.items()):
        fitted = fit_track(rows, settings, species=classes.get(track_id),
                           metres_per_unit=None if scale is None else scale.metres_per_unit)
        if not fitted:
            continue
        boxes = [{"frame": b.frame, "center": [float(v) for v in b.box.center],
                  "dims": [float(v) for v in b.box.dims],
                  "quat": [float(v) for v in b.box.quat_wxyz],
                  "heading_confidence": b.heading_confidence, "n_points": b.n_points,
                  "confidence": b.confidence, "inliers": b.inliers,
                  "silhouette": b.silhouette}
                 for b in fitted]
        n_boxes += len(boxes)
        events.append(BoxesFitted(video_id=video_id, run_id=run_id,
                                  track_run_id=track_run.run_id, track_id=int(track_id),
                                  up="gimbal" if given.gravity else "none", boxes=boxes))
    n_tracks = len(events)
    events.append(FittingRan(video_id=video_id, run_id=run_id,
                             track_run_id=track_run.run_id,
                             settings=fit_settings(lift_config, settings),
                             n_tracks=n_tracks, n_boxes=n_boxes,
                             scale=None if scale is None else scale.to_dict()))
    append_run(session, video_id, events, "fit", run_id)
    return FitResult(video_id, run_id, n_tracks, n_boxes, given.n_detections - n_boxes,
                     "gimbal" if given.gravity else "none", warnings, scale)


def lift_tracks(given: FitInput, lift_config: LiftConfig, *, boxes: bool = False,
                ground: bool = False) -> tuple[dict[int, list[ClusterFit]], MetricScale | None]:
    """Every tracked detection of ``given`` lifted (`fit_clusters`; ``boxes`` also fits
    each cluster's per-frame PCA box, ``ground`` measures the ground around each mask),
    by track in frame order, and the video's metric scale measured on the same depth
    maps as they pass."""
    from wildlift.annotate.fit import fit_clusters
    from wildlift.annotate.scale import camera_height, metric_scale

    size = [given.record.height, given.record.width]
    heights: dict[int, float | None] = {}

    def measured() -> Iterator[tuple[Reconstruction, np.ndarray | None, list[dict[str, Any]]]]:
        for recon, up, dets in given.frames:
            if up is not None:
                heights[recon.frame] = camera_height(
                    recon, [{"size": size, "counts": d["rle"]} for d in dets], up)
            yield recon, up, dets

    clusters: dict[int, list[ClusterFit]] = {}
    for cluster in fit_clusters(measured(), lift_config, size=size, boxes=boxes,
                                ground=ground):
        clusters.setdefault(cluster.track_id, []).append(cluster)
    return clusters, metric_scale(heights, given.altitude)


def fit_settings(lift_config: LiftConfig, fit: FitSettings) -> dict[str, Any]:
    """A fitting run's settings as `FittingRan` records them (and the pipeline compares)."""
    return {"lift": dataclasses.asdict(lift_config), "fit": fit.to_dict()}


@dataclasses.dataclass(frozen=True)
class FitInput:
    """What `fit_video` fits, read at one position (`fit_input`); the evaluation's raw fits
    take the same."""

    record: reads.VideoRecord
    track_run: reads.Run
    n_detections: int
    """The tracked detections, each a cluster to fit."""
    gravity: bool
    """Whether every frame has the gimbal's up (the fit's vertical)."""
    frames: Iterator[tuple[Reconstruction, np.ndarray | None, list[dict[str, Any]]]]
    """`fit_clusters`' input; each frame's depth is read only when the fit reaches it."""
    altitude: dict[int, float | None]
    """Each frame's ``rel_alt`` (metres above the take-off point) from the telemetry."""


def fit_input(session: Session, video_id: str) -> FitInput:
    """The video, its latest tracking run and its tracked detections by frame."""
    from wildlift import reads

    with session.reading():
        record = reads.video(session, video_id)
        recon = reads.reconstruction(session, record)
        track_run = reads.latest_run(session, video_id, "track")
        if track_run is None:
            raise InputError(f"video {video_id!r} has no tracks; run `wildlift track` first")
        detections = reads.tracked_detections(session, video_id)
        altitude = {r["frame"]: r["rel_alt"] for r in session.rows(
            "SELECT frame, rel_alt FROM frames WHERE video_id = ?", [video_id])}
    by_frame: dict[int, list[dict[str, Any]]] = {}
    for d in detections:
        by_frame.setdefault(d["frame"], []).append(d)

    def frames() -> Iterator[tuple[Reconstruction, np.ndarray | None, list[dict[str, Any]]]]:
        for frame, dets in sorted(by_frame.items()):
            yield recon.load(frame), recon.cameras[frame].up_world, dets

    gravity = all(c.up_world is not None for c in recon.cameras.values())
    return FitInput(record, track_run, len(detections), gravity, frames(), altitude)


def _edited_on_another_run(session: Session, video_id: str, track_run: str
                           ) -> tuple[str, ...]:
    """A warning when people edited tracks that were fitted on another tracking run: a new
    tracking run's ids need not be the same animals, and its merges and splits are gone
    (the edits stay in the log and apply by track id)."""
    edited = session.rows("SELECT DISTINCT h.track_id FROM history h JOIN box_fits f "
                          "USING (video_id, track_id) WHERE h.video_id = ? AND f.track_run_id "
                          "<> ? ORDER BY 1", [video_id, track_run])
    if not edited:
        return ()
    tracks = number_ranges([r["track_id"] for r in edited])
    return (f"tracks {tracks} of {video_id!r} were edited on an earlier tracking run; this fit "
            "is of a new one, whose track ids need not be the same animals and which has "
            "none of the merges and splits: check those tracks (their edits stay applied by "
            "track id, and in the history)",)


# --- edits -------------------------------------------------------------------------------
# Every edit reads what it checks in one go, with the version of the track's stream it
# read; the append expects that version (or the one the caller saw), so an edit is never
# written over a state it did not check. While another process holds the store (the box
# tool), the reads come from its snapshot and the edit goes through the inbox.


@dataclasses.dataclass(frozen=True)
class EditResult:
    stream_id: str
    version: int
    """The track stream's version after the edit (pass it with the next one)."""
    held_by: int | None = None
    """The process that holds the store, when the edit went through its inbox."""
    pending: Path | None = None
    """The inbox segment, when the holder had not taken it within `INBOX_WAIT_S`: it is
    applied at ``version`` unless the track changes first."""
    new_track_id: int | None = None
    """A split's new track."""


def _missing_track(opened: Store, video_id: str, track_id: int) -> InputError:
    """Why a track has no boxes: the video is unknown, or it has no boxes (not fitted), or
    the track is not one of them."""
    has_boxes = opened.query("SELECT count(*) AS n FROM boxes WHERE video_id = ?",
                             [video_id]).to_pylist()[0]["n"]
    if has_boxes:
        return InputError(f"video {video_id!r} has no boxes for track {track_id}; its tracks "
                          f"are {number_ranges(_tracks(opened, video_id))}")
    videos = [r["video_id"] for r in opened.query(
        "SELECT video_id FROM videos ORDER BY video_id").to_pylist()]
    if video_id in videos:
        return InputError(f"video {video_id!r} has no boxes yet; run `wildlift fit` first")
    known = f"it has {', '.join(videos[:8])}" if videos else "it has no videos yet"
    return InputError(f"video {video_id!r} is not in the store ({known})")


def _box(opened: Store, video_id: str, track_id: int, frame: int, *,
         nearest: bool = False) -> dict[str, Any]:
    """The effective box of the track at ``frame``; with ``nearest``, the box of the
    nearest frame that has one (to start a box in a gap of the track)."""
    rows = opened.rows("SELECT * FROM boxes WHERE video_id = ? AND track_id = ? AND "
                       "frame = ?", [video_id, track_id, frame])
    if not rows and nearest:
        rows = opened.rows("SELECT * FROM boxes WHERE video_id = ? AND track_id = ? ORDER BY "
                           "abs(frame - ?) LIMIT 1", [video_id, track_id, frame])
    if rows:
        return rows[0]
    if not opened.rows("SELECT count(*) AS n FROM boxes WHERE video_id = ? AND track_id = ?",
                       [video_id, track_id])[0]["n"]:
        raise _missing_track(opened, video_id, track_id)
    raise InputError(f"track {track_id} of {video_id!r} has no box at frame {frame}")


_Edit = TypeVar("_Edit", bound=Callable[..., Any])


def _one_open(edit: _Edit) -> _Edit:
    """An edit service whose reads and append share one open of the store (see
    `Session.operation`)."""
    @functools.wraps(edit)
    def run(store: SessionLike, *args: Any, **kwargs: Any) -> Any:
        session = as_session(store)
        with session.operation():
            return edit(session, *args, **kwargs)

    return cast(_Edit, run)


def _commit(session: Session, stream: str, events: Sequence[DomainEvent],
            expected_version: int | None, read_version: int, *,
            checks: Sequence[tuple[str, int]] = (), new_track_id: int | None = None,
            actor: str | None = None) -> EditResult:
    """Append ``events`` to ``stream`` at the version the caller saw (``expected_version``)
    or, without one, the version the edit read what it checked at, with the version
    ``checks`` of other streams in the same transaction; through the holder's inbox while
    the store is held. ``actor`` is who made the edit (default: this process's user)."""
    expected = read_version if expected_version is None else expected_version
    who = actor or default_actor()
    batches = [AppendBatch(stream_id=stream, expected_version=expected,
                           events=[e.to_new_event(actor=who) for e in events])]
    batches += [AppendBatch(stream_id=s, events=[], expected_version=v) for s, v in checks]
    outcome = session.append(batches, wait_s=INBOX_WAIT_S, actor=who)
    if outcome.results is not None:
        return EditResult(stream, outcome.results[0].stream_version,
                          new_track_id=new_track_id)
    return EditResult(stream, expected + len(events), held_by=outcome.held_by,
                      pending=None if outcome.ingested else outcome.segment,
                      new_track_id=new_track_id)


def _edit(session: Session, video_id: str, track_id: int, event: DomainEvent,
          expected_version: int | None, read_version: int, actor: str | None) -> EditResult:
    """One event on the track's stream (see `_commit`)."""
    return _commit(session, track_stream(video_id, track_id), [event], expected_version,
                   read_version, actor=actor)


@_one_open
def set_box(store: SessionLike, video_id: str, track_id: int, frame: int, *,
            center: Sequence[float] | None = None, dims: Sequence[float] | None = None,
            quat: Sequence[float] | None = None, expected_version: int | None = None,
            actor: str | None = None,
            source: str = "edited", track_wide: bool = True) -> EditResult:
    """Set any of the box's centre, dims and rotation (wxyz) at a frame (6-DOF); in a gap
    of the track, what is not given comes from the nearest box.

    New ``dims`` are the animal's size: with ``track_wide`` (the default) every box of the
    track takes them in the same commit (its automatic boxes by a `TrackDimsSet`, its
    other edited boxes each by a `BoxSet` that keeps their centre and rotation); without,
    only this frame's box changes."""
    session = as_session(store)
    with session.reading() as opened:
        box = _box(opened, video_id, track_id, frame, nearest=True)
        if box["frame"] != frame and not opened.rows(
                "SELECT count(*) AS n FROM frames WHERE video_id = ? AND frame = ?",
                [video_id, frame])[0]["n"]:
            raise InputError(f"video {video_id!r} has no frame {frame}")
        version = opened.stream_version(track_stream(video_id, track_id))
        resized = dims is not None and track_wide and list(dims) != [box["l"], box["w"], box["h"]]
        others = opened.query(
            "SELECT frame, center, quat, source FROM box_edits WHERE video_id = ? AND "
            "track_id = ? AND frame <> ? ORDER BY frame",
            [video_id, track_id, frame]).to_pylist() if resized else []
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
    d = [float(v) for v in d]
    events: list[DomainEvent] = [BoxSet(video_id=video_id, track_id=track_id, frame=frame,
                                        center=c, dims=d, quat=q, source=source)]
    if resized:
        events += [BoxSet(video_id=video_id, track_id=track_id, frame=r["frame"],
                          center=r["center"], dims=d, quat=r["quat"], source=r["source"])
                   for r in others]
        events.append(TrackDimsSet(video_id=video_id, track_id=track_id, frame=frame, dims=d))
    return _commit(session, track_stream(video_id, track_id), events, expected_version,
                   version, actor=actor)


def set_boxes(store: SessionLike, video_id: str, track_id: int, boxes: Sequence[dict[str, Any]],
              *, expected_version: int, actor: str | None = None) -> EditResult:
    """Several boxes (``{frame, center, dims, quat}``) of one track set as one atomic
    batch of edits, at the version the caller saw (the undo of a propagate)."""
    session = as_session(store)
    events = [BoxSet(video_id=video_id, track_id=track_id, frame=int(b["frame"]),
                     center=list(b["center"]), dims=list(b["dims"]), quat=list(b["quat"]),
                     source="edited") for b in boxes]
    return _commit(session, track_stream(video_id, track_id), events, expected_version,
                   expected_version, actor=actor)


def _checked(session: Session, video_id: str, track_id: int, frame: int) -> int:
    """The track's stream version, once its box at ``frame`` is known to exist."""
    with session.reading() as opened:
        _box(opened, video_id, track_id, frame)
        return opened.stream_version(track_stream(video_id, track_id))


@_one_open
def keyframe(store: SessionLike, video_id: str, track_id: int, frame: int, mode: str, *,
             expected_version: int | None = None, actor: str | None = None) -> EditResult:
    """Mark (``full``, ``semantic``) or unmark (``none``) a keyframe."""
    session = as_session(store)
    if mode not in ("full", "semantic", "none"):
        raise InputError(f"keyframe mode must be full, semantic or none, got {mode!r}")
    version = _checked(session, video_id, track_id, frame)
    return _edit(session, video_id, track_id,
                 KeyframeSet(video_id=video_id, track_id=track_id, frame=frame, mode=mode),
                 expected_version, version, actor)


@_one_open
def label_faces(store: SessionLike, video_id: str, track_id: int, frame: int, *, front: str,
                top: str, left: str, expected_version: int | None = None,
                actor: str | None = None) -> EditResult:
    """Say which of the frame's box axes are the front, top and left faces; back, bottom
    and right follow as the opposite ones."""
    session = as_session(store)
    complete_labels(front, top, left)  # refuses an impossible labelling before writing
    version = _checked(session, video_id, track_id, frame)
    return _edit(session, video_id, track_id,
                 FacesLabelled(video_id=video_id, track_id=track_id, frame=frame, front=front,
                               top=top, left=left), expected_version, version, actor)


@_one_open
def review(store: SessionLike, video_id: str, track_id: int, frame: int, verdict: str, *,
           expected_version: int | None = None, actor: str | None = None) -> EditResult:
    """Accept a box as it is, or reject it (not an animal)."""
    session = as_session(store)
    if verdict not in ("accepted", "rejected"):
        raise InputError(f"verdict must be accepted or rejected, got {verdict!r}")
    version = _checked(session, video_id, track_id, frame)
    return _edit(session, video_id, track_id,
                 BoxReviewed(video_id=video_id, track_id=track_id, frame=frame,
                             verdict=verdict), expected_version, version, actor)


def history(store: SessionLike, *, video_id: str | None = None, track_id: int | None = None,
            frame: int | None = None, as_of: str | None = None) -> list[dict[str, Any]]:
    """Every event that touched a box, oldest first, optionally as of an earlier point; a
    video or track the store does not have is an `InputError`, not an empty history."""
    session = as_session(store)
    where, params = [], []
    for column, value in (("video_id", video_id), ("track_id", track_id), ("frame", frame)):
        if value is not None:
            where.append(f"{column} = ?")
            params.append(value)
    sql = ("SELECT video_id, track_id, frame, global_position, actor, event_type, before, "
           "after, recorded_at FROM history" + (" WHERE " + " AND ".join(where) if where
                                                else "") + " ORDER BY global_position")
    with session.reading() as opened:
        rows = opened.query(sql, params, **parse_as_of(as_of)).to_pylist()
        if not rows and video_id is not None:
            _check_known(opened, video_id, track_id)
        return rows


def _check_known(opened: Store, video_id: str, track_id: int | None) -> None:
    """Refuse a video (or track of it) the store has never had."""
    known = opened.query("SELECT count(*) AS n FROM (SELECT video_id FROM videos WHERE "
                         "video_id = ? UNION ALL SELECT video_id FROM track_lineage WHERE "
                         "video_id = ?)", [video_id, video_id]).to_pylist()[0]["n"]
    if not known:
        raise _missing_track(opened, video_id, track_id or 0)
    if track_id is not None and not opened.query(
            "SELECT count(*) AS n FROM track_lineage WHERE video_id = ? AND track_id = ?",
            [video_id, track_id]).to_pylist()[0]["n"]:
        raise _missing_track(opened, video_id, track_id)


# --- tools that compute a box, then set it -------------------------------------------------


def _seen(opened: Store, video_id: str, track_id: int, expected_version: int | None) -> int:
    """The version a tool's box edit expects: the caller's, else the one the tool read the
    box it computes from at (so the box is never written over a newer track)."""
    if expected_version is not None:
        return expected_version
    return opened.stream_version(track_stream(video_id, track_id))


def _box_value(row: dict[str, Any]) -> Box:
    from wildlift.annotate.fit import Box

    return Box.from_quat([row["cx"], row["cy"], row["cz"]], [row["l"], row["w"], row["h"]],
                         [row["qw"], row["qx"], row["qy"], row["qz"]])


def _frame_points(session: Session, video_id: str, box: dict[str, Any], frame: int
                  ) -> tuple[np.ndarray, np.ndarray | None]:
    """The frame's whole pointmap (M, 3) and the points of the detection that ``box`` (a
    ``boxes`` row) was fitted to (N, 3; None when it has none)."""
    from wildlift import reads
    from wildlift.rt.lift import LiftConfig, lift

    with session.reading():
        record = reads.video(session, video_id)
        recon_run = reads.reconstruction(session, record)
        if frame not in recon_run.cameras:
            raise InputError(f"video {video_id!r} has no frame {frame}")
        rle = reads.detection_mask(session, video_id, frame, box["det_track_id"])
    recon = recon_run.load(frame)
    scene = recon.points_world().reshape(-1, 3)
    scene = scene[np.isfinite(scene).all(axis=1)]
    if rle is None:
        return scene, None
    cluster = lift(recon, [{"size": [record.height, record.width], "counts": rle}],
                   LiftConfig())[0]
    return scene, cluster.points_world if cluster.dropped is None else None


@_one_open
def snap_ground(store: SessionLike, video_id: str, track_id: int, frame: int, method: str, *,
                expected_version: int | None = None, actor: str | None = None) -> EditResult:
    """Stand the box on the ground: ``ransac`` (a plane through nearby scene points),
    ``percentile`` (the low percentile of nearby points) or ``track`` (the animal's own
    lowest points, its feet)."""
    from wildlift.annotate.ground import nearby, snap_percentile, snap_ransac, snap_track

    session = as_session(store)
    if method not in ("ransac", "percentile", "track"):
        raise InputError(f"snapping method must be ransac, percentile or track, got {method!r}")
    with session.reading() as opened:
        row = _box(opened, video_id, track_id, frame)
        expected = _seen(opened, video_id, track_id, expected_version)
    box = _box_value(row)
    scene, animal = _frame_points(session, video_id, row, frame)
    if method == "track":
        if animal is None:
            raise InputError(f"track {track_id} has no lifted points at frame {frame}")
        center = snap_track(box, animal)
    else:
        around = scene[nearby(scene, box)]
        if animal is not None:
            # The animal's own points are not ground.
            around = around[~box_contains(box, around)]
        center = snap_ransac(box, around) if method == "ransac" else snap_percentile(box, around)
    return set_box(session, video_id, track_id, frame, center=[float(v) for v in center],
                   expected_version=expected, source="snapped", actor=actor)


def box_contains(box: Box, points_world: np.ndarray) -> np.ndarray:
    """(M,) whether each point lies in ``box``."""
    local = (points_world - box.center) @ box.rotation
    return (np.abs(local) <= box.dims / 2).all(axis=1)


@_one_open
def proportions(store: SessionLike, video_id: str, track_id: int, frame: int, *,
                species: str | None = None, expected_version: int | None = None,
                actor: str | None = None) -> EditResult:
    """Give the box the species' l : w : h ratios, keeping its scale (see
    `apply_proportions`); the species defaults to the track's class."""
    from wildlift import reads
    from wildlift.annotate.proportions import apply_proportions, species_ratios

    session = as_session(store)
    with session.reading() as opened:
        box = _box(opened, video_id, track_id, frame)
        if species is None:
            species = reads.track_classes(session, video_id).get(track_id, "generic")
        expected = _seen(opened, video_id, track_id, expected_version)
    dims = apply_proportions(np.array([box["l"], box["w"], box["h"]]), species_ratios(species))
    return set_box(session, video_id, track_id, frame, dims=[float(v) for v in dims],
                   expected_version=expected, source="proportions", actor=actor)


@_one_open
def copy_box(store: SessionLike, video_id: str, track_id: int, frame: int, direction: str, *,
             expected_version: int | None = None, actor: str | None = None) -> EditResult:
    """Copy the box of the previous or next frame that has one onto ``frame``."""
    session = as_session(store)
    if direction not in ("prev", "next"):
        raise InputError(f"--from must be prev or next, got {direction!r}")
    op, order = ("<", "DESC") if direction == "prev" else (">", "ASC")
    with session.reading() as opened:
        rows = opened.query(f"SELECT * FROM boxes WHERE video_id = ? AND track_id = ? AND "
                            f"frame {op} ? ORDER BY frame {order} LIMIT 1",
                            [video_id, track_id, frame]).to_pylist()
        if not rows:
            _box(opened, video_id, track_id, frame, nearest=True)  # names an unknown track
            raise InputError(f"track {track_id} has no box before/after frame {frame} "
                             f"({direction})")
        expected = _seen(opened, video_id, track_id, expected_version)
    r = rows[0]
    return set_box(session, video_id, track_id, frame, center=[r["cx"], r["cy"], r["cz"]],
                   dims=[r["l"], r["w"], r["h"]], quat=[r["qw"], r["qx"], r["qy"], r["qz"]],
                   expected_version=expected, source="copied", track_wide=False,
                   actor=actor)


@_one_open
def propagate(store: SessionLike, video_id: str, track_id: int, from_frame: int, *,
              expected_version: int | None = None, actor: str | None = None) -> EditResult:
    """Give every frame of the track the dims and orientation of ``from_frame``'s box,
    keeping each frame's centre: one atomic batch of edits."""
    session = as_session(store)
    with session.reading() as opened:
        source = _box(opened, video_id, track_id, from_frame)
        rows = opened.query("SELECT frame, cx, cy, cz FROM boxes WHERE video_id = ? AND "
                            "track_id = ? ORDER BY frame", [video_id, track_id]).to_pylist()
        version = opened.stream_version(track_stream(video_id, track_id))
    dims = [source["l"], source["w"], source["h"]]
    quat = [source["qw"], source["qx"], source["qy"], source["qz"]]
    events = [BoxSet(video_id=video_id, track_id=track_id, frame=r["frame"],
                     center=[r["cx"], r["cy"], r["cz"]], dims=dims, quat=quat,
                     source="propagated") for r in rows]
    return _commit(session, track_stream(video_id, track_id), events, expected_version,
                   version, actor=actor)


def _tracks(opened: Store, video_id: str) -> list[int]:
    return [r["track_id"] for r in opened.query(
        "SELECT DISTINCT track_id FROM boxes WHERE video_id = ? ORDER BY 1",
        [video_id]).to_pylist()]


@_one_open
def merge(store: SessionLike, video_id: str, track_id: int, other_track_id: int, *,
          prefer: int | None = None, expected_version: int | None = None,
          actor: str | None = None) -> EditResult:
    """Join ``other_track_id`` into ``track_id``: they are one animal.

    Two boxes in one frame are two animals, so where both tracks have a box the merge is
    refused, naming the frames, unless it is decided: a rejected box gives way to one that
    is not, and ``prefer`` (one of the two track ids) says whose box joins the merged
    track at the other such frames. The box that does not join stays on
    ``other_track_id``: a merge drops no box. A merge that would change a box (a full
    keyframe that joins interpolates over the other track's frames) is refused too."""
    session = as_session(store)
    if track_id == other_track_id:
        raise InputError("a track cannot be merged with itself")
    if prefer is not None and prefer not in (track_id, other_track_id):
        raise InputError(f"--prefer {prefer}: give one of the two tracks, {track_id} or "
                         f"{other_track_id}")
    stream, other = track_stream(video_id, track_id), track_stream(video_id, other_track_id)
    with session.reading() as opened:
        tracks = _tracks(opened, video_id)
        for t in (track_id, other_track_id):
            if t not in tracks:
                raise _missing_track(opened, video_id, t)
        choice = None if prefer is None else "kept" if prefer == track_id else "merged"
        rows, table = store_reads(opened)
        plan = plan_merge(box_frames(rows, video_id, track_id),
                          box_frames(rows, video_id, other_track_id), choice)
        if plan.unresolved:
            raise InputError(
                f"tracks {track_id} and {other_track_id} both have a box at "
                f"{len(plan.unresolved)} frames ({number_ranges(plan.unresolved)}): two boxes in "
                f"one frame are two animals. Say whose box joins the merged track there "
                f"(--prefer {track_id} or --prefer {other_track_id}; the other stays on "
                f"track {other_track_id}), or reject the wrong boxes first")
        states = [track_state(rows, table, video_id, t) for t in (track_id, other_track_id)]
        versions = opened.stream_version(stream), opened.stream_version(other)
    # The merged track is one animal with one size (the kept track's, else the other's):
    # boxes that take it change by the merge's intent, not by interpolation.
    changed = merge_changes(*(dataclasses.replace(st, dims=None) for st in states), plan)
    if changed:
        raise InputError(
            f"merging tracks {track_id} and {other_track_id} would change or add boxes at "
            f"frames {number_ranges(changed)}: full keyframes of the two would interpolate across "
            "them; unset the keyframes at the ends first (wildlift edit keyframe --unset)")
    return _commit(session, stream, [TracksMerged(
        video_id=video_id, track_id=track_id, merged_track_id=other_track_id,
        prefer=choice or "kept")], expected_version, versions[0],
        checks=[(other, versions[1])], actor=actor)


@_one_open
def split(store: SessionLike, video_id: str, track_id: int, frame: int, *,
          expected_version: int | None = None, actor: str | None = None) -> EditResult:
    """From ``frame`` on, the track is a new animal with a new track id (in the result)."""
    session = as_session(store)
    with session.reading() as opened:
        span = opened.query("SELECT min(frame) AS first, max(frame) AS last FROM boxes "
                            "WHERE video_id = ? AND track_id = ?",
                            [video_id, track_id]).to_pylist()[0]
        first, last = span["first"], span["last"]
        if first is None:
            raise _missing_track(opened, video_id, track_id)
        if frame <= first:
            raise InputError(f"track {track_id} starts at frame {first}; split after it")
        if frame > last:
            # Nothing would move: the new track would hold no box.
            raise InputError(f"track {track_id} ends at frame {last}; split at or before it")
        # A fresh id, above every id the video's tracks ever had.
        used = opened.query("SELECT max(t) AS t FROM (SELECT max(track_id) AS t FROM "
                            "track_lineage WHERE video_id = ? UNION ALL SELECT max(track_id) "
                            "FROM tracklets WHERE video_id = ?)", [video_id] * 2
                            ).to_pylist()[0]["t"]
        version = opened.stream_version(track_stream(video_id, track_id))
    new = int(used) + 1
    return _commit(session, track_stream(video_id, track_id),
                   [TrackSplit(video_id=video_id, track_id=track_id, frame=frame,
                               new_track_id=new)], expected_version, version,
                   new_track_id=new, actor=actor)


# --- undo ----------------------------------------------------------------------------------
# An edit is undone by compensating events built from the history's ``before``: the log
# keeps both. A merge is undone by a split where the merged track began after the kept one
# ended; splits, other merges and a box made where there was none have no compensation.


def last_commit(store: SessionLike, video_id: str, track_id: int) -> tuple[int, int]:
    """The stream versions (before, after) of the track's last commit: its last events
    that were appended together (one edit command's batch: one timestamp, contiguous
    positions)."""
    rows = as_session(store).rows(
        "SELECT stream_version, global_position FROM events WHERE stream_id = ? AND "
        "recorded_at = (SELECT max(recorded_at) FROM events WHERE stream_id = ?) "
        "ORDER BY stream_version DESC", [track_stream(video_id, track_id)] * 2)
    if not rows:
        raise InputError(f"track {track_id} of {video_id!r} has no edits to undo")
    before = rows[0]["stream_version"] - 1
    for previous, row in zip(rows, rows[1:], strict=False):
        if row["global_position"] != previous["global_position"] - 1:
            break
        before = row["stream_version"] - 1
    return before, rows[0]["stream_version"]


def plan_undo(store: SessionLike, video_id: str, track_id: int, version_before: int,
              version_after: int) -> list[DomainEvent]:
    """The compensating events of the edit that took the track's stream from
    ``version_before`` to ``version_after``; an `InputError` saying why where there are
    none."""
    rows = as_session(store).rows("""
        SELECT h.event_type, h.track_id, h.frame, h.before, h.after, h.global_position
        FROM history h JOIN events e ON e.global_position = h.global_position
        WHERE e.stream_id = ? AND e.stream_version > ? AND e.stream_version <= ?
        ORDER BY h.global_position""", [track_stream(video_id, track_id), version_before,
                                         version_after])
    if not rows:
        raise InputError("its events are not in the history")
    kinds = {r["event_type"] for r in rows}
    olds = [json.loads(r["before"]) if r["before"] else None for r in rows]
    t = track_id
    if kinds == {"TracksMerged"}:
        # Last merged, first out: each split parts the track as it was before that merge.
        return [e for old in reversed(olds) for e in _unmerge(video_id, t, old)]
    if kinds & {"TracksMerged", "TrackSplit"}:
        raise InputError("splits cannot be compensated; merge the tracks again")
    if kinds <= {"BoxSet", "TrackDimsSet"} and "BoxSet" in kinds:
        boxes = [(r, o) for r, o in zip(rows, olds, strict=True) if r["event_type"] == "BoxSet"]
        made = [r["frame"] for r, o in boxes if o is None]
        if made:
            raise InputError(f"it made a box at frame {number_ranges(made)} where there was "
                             "none; no event removes a box (reject it instead)")
        undone: list[DomainEvent] = [
            BoxSet(video_id=video_id, track_id=t, frame=r["frame"], center=o["center"],
                   dims=o["dims"], quat=o["quat"], source="edited") for r, o in boxes]
        # A track-wide size goes back to the one before (None: the fit's own).
        undone += [TrackDimsSet(video_id=video_id, track_id=t, frame=r["frame"],
                                dims=o["dims"] if o else None)
                   for r, o in zip(rows, olds, strict=True) if r["event_type"] == "TrackDimsSet"]
        return undone
    if len(rows) != 1:
        raise InputError("it wrote several kinds of events")
    row, old = rows[0], olds[0]
    frame = row["frame"]
    if row["event_type"] == "KeyframeSet":
        return [KeyframeSet(video_id=video_id, track_id=t, frame=frame,
                            mode=(old or {}).get("mode", "none"))]
    if row["event_type"] == "FacesLabelled":
        if old is None:
            raise InputError("the box had no face labels before")
        return [FacesLabelled(video_id=video_id, track_id=t, frame=frame, front=old["front"],
                              top=old["top"], left=old["left"])]
    if row["event_type"] == "BoxReviewed":
        if old is None:
            raise InputError("the box was not reviewed before, and no event un-reviews one")
        return [BoxReviewed(video_id=video_id, track_id=t, frame=frame,
                            verdict=old["verdict"])]
    raise InputError(f"{row['event_type']} cannot be compensated")


def _unmerge(video_id: str, kept: int, before: dict[str, Any] | None) -> list[DomainEvent]:
    """The split that takes a merged track out again: possible where it began after the
    kept track ended (as the stitching's merges do), so one split frame parts them."""
    spans = (before or {}).get("spans")
    if spans is None:
        raise InputError("this merge was recorded before merges kept what an undo needs; "
                         "split the track by hand")
    gone = int(before["tracks"][1])
    ours, theirs = spans[str(kept)], spans[str(gone)]
    if ours is None or theirs is None or theirs[0] <= ours[1]:
        raise InputError(f"track {gone} did not begin after track {kept} ended, so no one "
                         f"frame parts them again; split the track by hand")
    undone: list[DomainEvent] = [TrackSplit(video_id=video_id, track_id=kept,
                                            frame=int(theirs[0]), new_track_id=gone)]
    if before.get("took_size"):
        # The merge gave the kept track the size a person set for the other one.
        undone.append(TrackDimsSet(video_id=video_id, track_id=kept, frame=int(ours[0])))
    return undone


def apply_undo(store: SessionLike, video_id: str, track_id: int,
               events: Sequence[DomainEvent], *, expected_version: int,
               actor: str | None = None) -> EditResult:
    """Append `plan_undo`'s events, refused (`ConcurrencyError`) when the track moved past
    ``expected_version``: only a track's last edit is undone."""
    return _commit(as_session(store), track_stream(video_id, track_id), events,
                   expected_version, expected_version, actor=actor)


@_one_open
def undo(store: SessionLike, video_id: str, track_id: int, *,
         expected_version: int | None = None, actor: str | None = None) -> EditResult:
    """Undo the track's last edit (`last_commit`) with compensating events."""
    session = as_session(store)
    with session.reading() as opened:
        if not session.rows("SELECT 1 FROM track_lineage WHERE video_id = ? AND track_id = ?",
                            [video_id, track_id]):
            raise _missing_track(opened, video_id, track_id)
        before, after = last_commit(session, video_id, track_id)
        events = plan_undo(session, video_id, track_id, before, after)
    return apply_undo(session, video_id, track_id, events,
                      expected_version=after if expected_version is None else expected_version,
                      actor=actor)


def add_note(store: SessionLike, video_id: str, text: str, *, track_id: int | None = None,
             frame: int | None = None, actor: str | None = None) -> None:
    """Append a `NoteAdded` about the video (a track and frame of it) to the video's stream:
    the inbox when another process holds the store, as ``wildlift store append`` does."""
    event = NoteAdded(video_id=video_id, text=text, track_id=track_id, frame=frame)
    as_session(store).append([AppendBatch(stream_id=video_stream(video_id),
                                          events=[event.to_new_event(
                                              actor=actor or default_actor())])])
