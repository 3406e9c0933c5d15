"""The I/O shell of WildLIFT-RT: each stage reads the views, runs its pure core or a
backend, writes artifacts, and appends its events as one atomic batch.

Each stage takes the operation's `Session` (or a store path: a session of its own). A
stage holds the database only to read what it needs (one ``reading()``) and to append at
the end; while another process holds it, the stage reads the snapshot and writes an
inbox segment.
"""

from __future__ import annotations

import contextlib
import dataclasses
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from store import AppendBatch, uuid7
from wildlift import __version__, reads
from wildlift.errors import InputError, TelemetryError, number_ranges
from wildlift.events import (
    DetectionsRecorded,
    DomainEvent,
    FrameReconstructed,
    FrameTracked,
    ReconstructionRan,
    SegmentationRan,
    TelemetryMatched,
    TrackingRan,
    VideoRegistered,
    VideoReplaced,
    video_stream,
)
from wildlift.io import rle as rle_io
from wildlift.io.telemetry import cue_times, match_frames, read_telemetry
from wildlift.rt.lift import LiftConfig, lift
from wildlift.rt.track import Observation, TrackerConfig, track
from wildlift.rt.types import ReconstructionBackend, SegmentationBackend
from wildlift.rt.video import default_video_id, probe, read_frames, sample, sha256_of
from wildlift.session import Session, SessionLike, as_session

_TELEMETRY_FIELDS = ("lat", "lon", "rel_alt", "abs_alt", "focal_len", "dzoom_ratio",
                     "gimbal_pitch", "gimbal_roll", "gimbal_yaw", "drone_pitch", "drone_roll",
                     "drone_yaw")


@dataclass(frozen=True)
class StageResult:
    """What a stage did: its run, counts for the summary line, and where the events went."""

    video_id: str
    run_id: str
    counts: dict[str, int]
    segment: Path | None = None
    held_by: int | None = None
    warnings: tuple[str, ...] = ()
    """What the stage accepted but the user should know (one line each)."""


def stage_actor(stage: str) -> str:
    """The actor of a pipeline stage's events."""
    return f"pipeline:{stage}@{__version__}"


def append_run(session: Session, video_id: str, events: list[DomainEvent], stage: str,
               run_id: str) -> tuple[Path | None, int | None]:
    """Append a stage's events to the video's stream in one batch (or the inbox while the
    store is held); the inbox segment and the holder's pid, if it went there."""
    batch = AppendBatch(
        stream_id=video_stream(video_id),
        events=[e.to_new_event(actor=stage_actor(stage), correlation_id=run_id)
                for e in events])
    outcome = session.append([batch])
    return outcome.segment, outcome.held_by


# --- ingest ------------------------------------------------------------------------------


def check_prompt(prompt: Sequence[str]) -> None:
    """Each species word of a prompt: letters (and spaces, hyphens), at most 64 long."""
    for word in prompt:
        text = word.strip()
        if text and (len(text) > 64 or not _PROMPT_WORD.fullmatch(text)):
            raise InputError(f"the prompt {text[:64]!r} is not a species name: letters, "
                             "spaces, hyphens and apostrophes only, at most 64")


_PROMPT_WORD = re.compile(r"[^\W\d_]+(?:[ '-][^\W\d_]+)*")


TELEMETRY_MIN_SHARE = 0.9
"""Below this share of sampled frames with a telemetry cue, ingest refuses the telemetry
unless asked (``partial_telemetry``): one cue per frame is what a DJI SRT of the flight
gives, so fewer is most likely another flight's log or a cut one."""


def choose_video_id(store: SessionLike, video: Path, sha256: str | None = None) -> str:
    """The default id of ``video`` in the store: its file name (`default_video_id`), unless
    the store has another file under that name (every `wildlift sim` flight is
    ``video.mp4``; DJI cards restart at DJI_0001): then the name and the first 8 hex digits
    of the file's sha256. The file is hashed only when its name is taken."""
    return _free_video_id(video, reads.known_videos(store), sha256)


def _free_video_id(video: Path, known: dict[str, dict[str, Any]], sha256: str | None) -> str:
    stem = default_video_id(video)
    if stem not in known or known[stem]["sha256"] == (sha := sha256 or sha256_of(video)):
        return stem
    return f"{stem}-{sha[:8]}"


def ingest(store: SessionLike, video: Path, *, telemetry: Path | None = None,
           prompt: Sequence[str] = (), fps: float | None = None,
           video_id: str | None = None, replace: bool = False,
           partial_telemetry: bool = False) -> StageResult:
    """Register ``video``, sample its frames and match ``telemetry`` to them by time.

    A different file under a video id the store has is refused unless ``replace`` (then
    recorded as `VideoReplaced`), and so is the same file again once later stages ran on
    it (a new ingest clears their rows from the views); without ``video_id`` one is chosen
    that does not collide (`choose_video_id`). Telemetry that covers under
    `TELEMETRY_MIN_SHARE` of the frames is refused unless ``partial_telemetry``; any frame
    without a cue is named in a warning.
    """
    return _ingest(as_session(store), video, telemetry=telemetry, prompt=prompt, fps=fps,
                       video_id=video_id, replace=replace, partial_telemetry=partial_telemetry)


def _ingest(session: Session, video: Path, *, telemetry: Path | None, prompt: Sequence[str],
            fps: float | None, video_id: str | None, replace: bool,
            partial_telemetry: bool) -> StageResult:
    check_prompt(prompt)
    info = probe(video)
    frames = sample(info, fps)
    with session.reading() if session.exists() else contextlib.nullcontext():
        known = reads.known_videos(session)
        vid = video_id or _free_video_id(video, known, info.sha256)
        previous = known.get(vid)
        # Ingesting again starts the video over: its views lose what later stages made.
        later = ([s for s in reads.stages_run(session, vid) if s != "ingest"]
                 if previous else [])
    events: list[DomainEvent] = []
    if previous is not None and previous["sha256"] == info.sha256 and not replace:
        if later:
            raise InputError(
                f"video {vid!r} is already ingested and has its {', '.join(later)} runs; "
                "ingesting it again clears them from the views (their events stay): pass "
                "--replace to start it over, or use `wildlift run`, which reruns what follows")
    if previous is not None and previous["sha256"] != info.sha256:
        if not replace:
            raise InputError(
                f"video id {vid!r} is already {previous['path']} (sha256 "
                f"{previous['sha256'][:12]}), not {info.path} (sha256 {info.sha256[:12]}): give "
                "this file another --video-id, or --replace to make it that video (the "
                "earlier file's runs and edits stay in the history)")
        events.append(VideoReplaced(video_id=vid, previous_path=previous["path"],
                                    previous_sha256=previous["sha256"], path=str(info.path),
                                    sha256=info.sha256))
    events.append(VideoRegistered(
        video_id=vid, path=str(info.path), sha256=info.sha256, fps=info.fps,
        n_frames=info.n_frames, width=info.width, height=info.height,
        duration_s=info.duration_s, sample_fps=fps if fps and fps < info.fps else info.fps,
        species_prompt=[p.strip() for p in prompt if p.strip()],
        frames=[{"frame": f.frame, "source_frame": f.source_frame, "t": f.t} for f in frames]))
    counts = {"frames": len(frames)}
    warnings: list[str] = []
    if telemetry is not None:
        parsed = read_telemetry(telemetry)
        cues = match_frames(parsed, np.array([f.t for f in frames]))
        rows = []
        for f, cue in zip(frames, cues, strict=True):
            row: dict[str, Any] = {"frame": f.frame,
                                   "cue_index": None if cue is None else cue.index}
            for field in _TELEMETRY_FIELDS:
                row[field] = None if cue is None else getattr(cue, field)
            row["timestamp"] = (None if cue is None or cue.timestamp is None
                                else cue.timestamp.isoformat())
            rows.append(row)
        matched = sum(c is not None for c in cues)
        starts = cue_times(parsed)[0]
        span = f"{starts.min():.1f}-{starts.max():.1f} s" if starts.size else "untimed"
        if not matched:
            raise TelemetryError(
                f"{telemetry}: none of its {len(parsed.cues)} cues ({span}) falls on a frame "
                f"of {video} (0-{info.duration_s:.1f} s); is it this video's flight log?")
        if matched < len(frames):
            missing = [f.frame for f, c in zip(frames, cues, strict=True) if c is None]
            gap = (f"{telemetry}: only {matched} of the {len(frames)} frames have a telemetry "
                   f"cue (its {len(parsed.cues)} cues span {span} of a "
                   f"{info.duration_s:.1f} s video); frames {number_ranges(missing)} have none")
            if matched < TELEMETRY_MIN_SHARE * len(frames) and not partial_telemetry:
                raise TelemetryError(f"{gap}; is it this video's whole flight log? Pass "
                                     "--partial-telemetry to use it anyway")
            warnings.append(f"{gap}, so the fit and viewpoints of this video go without the "
                            "gimbal (vertical, bearings) for all its frames")
        events.append(TelemetryMatched(
            video_id=vid, source=str(Path(telemetry).resolve()), sha256=sha256_of(telemetry),
            family=parsed.family, n_cues=len(parsed.cues), n_skipped=len(parsed.skipped),
            frames=rows))
        counts.update(cues=len(parsed.cues), matched=matched, skipped=len(parsed.skipped))
    run_id = str(uuid7())
    segment, held = append_run(session, vid, events, "ingest", run_id)
    return StageResult(vid, run_id, counts, segment, held, tuple(warnings))


# --- reconstruction ----------------------------------------------------------------------


def reconstruct(store: SessionLike, video_id: str, backend: ReconstructionBackend
                ) -> StageResult:
    """Run ``backend`` over the video's sampled frames; depth and confidence of each frame
    become one artifact, its camera an event."""
    return _reconstruct(as_session(store), video_id, backend)


def _reconstruct(session: Session, video_id: str, backend: ReconstructionBackend
                 ) -> StageResult:
    record = reads.video(session, video_id)
    artifacts = session.artifacts
    run_id = str(uuid7())
    events: list[DomainEvent] = []
    for recon in backend.reconstruct(read_frames(record.path, record.frames)):
        ref = artifacts.put_arrays({"depth": recon.depth.astype(np.float32),
                                    "conf": recon.conf.astype(np.float32)})
        layout = recon.layout
        events.append(FrameReconstructed(
            video_id=video_id, run_id=run_id, frame=recon.frame,
            cam2world=[float(v) for v in recon.cam2world.ravel()],
            K=[float(v) for v in recon.K.ravel()], model_size=list(layout.model),
            resized=list(layout.resized), crop=list(layout.crop), artifact=ref.to_json()))
    if len(events) != len(record.frames):
        raise InputError(f"the {backend.name} backend returned {len(events)} of "
                         f"{len(record.frames)} frames; nothing was recorded")
    events.append(ReconstructionRan(video_id=video_id, run_id=run_id, backend=backend.name,
                                    settings=backend.describe(), n_frames=len(record.frames)))
    segment, held = append_run(session, video_id, events, "reconstruct", run_id)
    return StageResult(video_id, run_id, {"frames": len(record.frames)}, segment, held)


# --- segmentation ------------------------------------------------------------------------


def segment(store: SessionLike, video_id: str, backend: SegmentationBackend,
            prompt: Sequence[str] | None = None) -> StageResult:
    """Run ``backend`` over the video's sampled frames with the text prompt (default: the
    species given at ingest)."""
    return _segment(as_session(store), video_id, backend, prompt)


def _segment(session: Session, video_id: str, backend: SegmentationBackend,
             prompt: Sequence[str] | None) -> StageResult:
    record = reads.video(session, video_id)
    classes = tuple(prompt) if prompt else record.species_prompt
    if not classes:
        raise InputError(f"video {video_id!r} has no species prompt; pass --prompt")
    run_id = str(uuid7())
    events: list[DomainEvent] = []
    n_detections = 0
    for found in backend.segment(read_frames(record.path, record.frames), classes):
        rows = []
        for det_id, d in enumerate(found.detections):
            if list(d.rle["size"]) != [record.height, record.width]:
                raise InputError(f"frame {found.frame}: a mask of size {d.rle['size']} in a "
                                 f"{record.width}x{record.height} video")
            if not (np.isfinite(d.score) and np.isfinite(d.bbox).all()):
                raise InputError(f"frame {found.frame}: detection {det_id} has a score or box "
                                 "that is not finite")
            if rle_io.area(d.rle) == 0:
                raise InputError(f"frame {found.frame}: detection {det_id} has an empty mask")
            rows.append({"det_id": det_id, "class_name": d.class_name,
                         "score": min(max(float(d.score), 0.0), 1.0),
                         "bbox": [float(v) for v in d.bbox],
                         "rle": {"size": list(d.rle["size"]), "counts": d.rle["counts"]}})
        n_detections += len(rows)
        events.append(DetectionsRecorded(video_id=video_id, run_id=run_id, frame=found.frame,
                                         detections=rows))
    if len(events) != len(record.frames):
        raise InputError(f"the {backend.name} backend returned {len(events)} of "
                         f"{len(record.frames)} frames; nothing was recorded")
    if not n_detections:
        # Every later stage would run on nothing: most likely the prompt names no animal
        # in this footage (a typo, another species, or a word the model does not know).
        raise InputError(f"no {', '.join(classes)} found in any of the {len(record.frames)} "
                         f"frames of {video_id!r}; nothing was recorded: check the prompt")
    events.append(SegmentationRan(video_id=video_id, run_id=run_id, backend=backend.name,
                                  prompt=list(classes), settings=backend.describe(),
                                  n_frames=len(record.frames), n_detections=n_detections))
    segment_path, held = append_run(session, video_id, events, "segment", run_id)
    return StageResult(video_id, run_id, {"frames": len(record.frames),
                                          "detections": n_detections}, segment_path, held)


# --- lifting and tracking ----------------------------------------------------------------


def track_video(store: SessionLike, video_id: str, *, lift_config: LiftConfig | None = None,
                tracker_config: TrackerConfig | None = None) -> StageResult:
    """Lift every detection to a 3D cluster and track the clusters with the Kalman tracker."""
    return _track(as_session(store), video_id, lift_config or LiftConfig(),
                      tracker_config or TrackerConfig())


def _track(session: Session, video_id: str, lift_config: LiftConfig,
           tracker_config: TrackerConfig) -> StageResult:
    with session.reading():
        record = reads.video(session, video_id)
        recon = reads.reconstruction(session, record)
        detections = reads.detections(session, video_id)
        seg = reads.latest_run(session, video_id, "segment")
    if seg is None:
        raise InputError(f"video {video_id!r} has no segmentation; run `wildlift segment` first")
    seg_run = seg.run_id
    recon_run = recon.run_id
    by_frame: dict[int, list[dict[str, Any]]] = {f.frame: [] for f in record.frames}
    for d in detections:
        by_frame[d["frame"]].append(d)
    size = [record.height, record.width]
    clusters: dict[int, list[Any]] = {}
    observations: list[list[Observation]] = []
    for f in record.frames:
        dets = by_frame[f.frame]
        masks = [{"size": size, "counts": d["rle"]} for d in dets]
        frame_recon = recon.load(f.frame) if dets else None
        lifted = lift(frame_recon, masks, lift_config) if frame_recon is not None else []
        eye = None if frame_recon is None else np.asarray(frame_recon.cam2world[:3, 3], float)
        clusters[f.frame] = lifted
        observations.append([
            Observation(frame=f.frame, det_index=d["det_id"], class_name=d["class"],
                        centroid=c.centroid, mask=m, size=float(np.max(c.extent)),
                        score=float(d["score"]), eye=eye)
            for d, c, m in zip(dets, lifted, masks, strict=True) if c.dropped is None])
    assignments = {(a.frame, a.det_index): a for a in track(observations, tracker_config)}
    run_id = str(uuid7())
    events: list[DomainEvent] = []
    n_dropped = 0
    for f in record.frames:
        rows = []
        for d, c in zip(by_frame[f.frame], clusters[f.frame], strict=True):
            a = assignments.get((f.frame, d["det_id"]))
            # Without a track: the lift dropped it, or its track never confirmed.
            n_dropped += c.dropped is not None or (a is not None and a.track_id is None)
            rows.append({
                "det_id": d["det_id"], "n_raw": int(c.n_raw), "n_points": int(c.n_points),
                "centroid": None if c.centroid is None else [float(v) for v in c.centroid],
                "extent": None if c.extent is None else [float(v) for v in c.extent],
                "dropped": c.dropped if a is None else a.reason,
                "track_id": None if a is None or a.track_id is None else int(a.track_id),
                "reidentified": bool(a is not None and a.reidentified)})
        events.append(FrameTracked(video_id=video_id, run_id=run_id, seg_run_id=seg_run,
                                   recon_run_id=recon_run, frame=f.frame, detections=rows))
    assigned = [a for a in assignments.values() if a.track_id is not None]
    n_tracks = len({a.track_id for a in assigned})
    events.append(TrackingRan(video_id=video_id, run_id=run_id, seg_run_id=seg_run,
                              recon_run_id=recon_run, lift=dataclasses.asdict(lift_config),
                              tracker=tracker_config.to_dict(), n_tracks=n_tracks,
                              n_assigned=len(assigned), n_dropped=n_dropped))
    segment_path, held = append_run(session, video_id, events, "track", run_id)
    return StageResult(video_id, run_id, {"tracks": n_tracks, "assigned": len(assigned),
                                          "dropped": n_dropped}, segment_path, held)


