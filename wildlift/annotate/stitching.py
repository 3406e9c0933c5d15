"""The stitching stage: link a fitted video's tracks across gaps (`wildlift.rt.stitch`).

It runs after the fit, on the tracks as they are now (people's merges and splits
included), because it compares the tracks' sizes and the fit gives each track one. Each
link is a `TracksMerged` of the later track into the earlier, appended by the stage's
actor with its evidence, so it is in the history like a person's merge and is undone the
same way (`wildlift edit undo` on the kept track).

Where the settings weigh appearance, it decodes the frames of each track's first and last
detections (only those) to describe how the animal looks there
(`wildlift.rt.appearance`); a video whose file has moved is stitched without.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from store import AppendBatch, Store, uuid7
from wildlift import reads
from wildlift.annotate.effective import merge_changes, plan_merge
from wildlift.errors import InputError, number_ranges
from wildlift.events import StitchingRan, TracksMerged, track_stream, video_stream
from wildlift.rt.appearance import colour_descriptor
from wildlift.rt.service import stage_actor
from wildlift.rt.stitch import Link, StitchConfig, Tracklet, chains, stitch
from wildlift.rt.video import read_frames
from wildlift.session import Session, SessionLike, as_session
from wildlift.views.annotate import box_frames, store_reads, track_state


@dataclasses.dataclass(frozen=True)
class StitchResult:
    video_id: str
    run_id: str
    n_tracks: int
    links: tuple[Link, ...]
    """As merged: ``kept`` is the track each ``merged`` joined (the first of a chain)."""
    segment: Path | None = None
    held_by: int | None = None
    warnings: tuple[str, ...] = ()
    """Links it did not make, and why (one line each)."""


@dataclasses.dataclass(frozen=True)
class StitchInput:
    tracklets: list[Tracklet]
    fps: float
    track_run_id: str
    fit_run_id: str
    warnings: tuple[str, ...] = ()


def stitch_input(session: Session, video_id: str, config: StitchConfig | None = None
                 ) -> StitchInput:
    """The video's tracks as the stitching reads them: each box that has a detection
    gives the detection's centroid and the frame's camera centre; a track's size is the
    median of its boxes' largest dimension; its appearance (where ``config`` weighs it)
    the median descriptor of its first and of its last ``end_detections`` masks."""
    config = config or StitchConfig()
    video = reads.video(session, video_id, need_file=False)
    track_run = reads.latest_run(session, video_id, "track")
    runs = reads.fitted_runs(session, video_id)
    if track_run is None or not runs:
        raise InputError(f"video {video_id!r} has no fitted boxes; run `wildlift fit` first")
    if len(runs) != 1 or runs[0][1] != track_run.run_id:
        raise InputError(f"the boxes of {video_id!r} are not fitted to its latest tracks; "
                         "run `wildlift fit` first")
    rows = reads.box_detections(session, video_id)
    classes = reads.track_classes(session, video_id)
    by_track: dict[int, list[dict]] = {}
    for r in rows:
        by_track.setdefault(r["track_id"], []).append(r)
    warnings: list[str] = []
    seen: dict[int, np.ndarray | None] = {}
    if config.appearance_weight > 0 or config.appearance_gate is not None:
        if video.path.is_file():
            seen = _appearances(video, by_track, config.end_detections)
        else:
            warnings.append(f"{video.path}: the video has moved, so tracks are linked "
                            "without their appearance")
    tracklets = []
    for track_id, rs in by_track.items():
        cam2world = np.array([r["cam2world"] for r in rs], dtype=float).reshape(-1, 4, 4)
        tracklets.append(Tracklet(
            track_id=int(track_id), class_name=classes.get(track_id) or "",
            frames=np.array([r["frame"] for r in rs], dtype=int),
            positions=np.array([[r["x"], r["y"], r["z"]] for r in rs], dtype=float),
            eyes=cam2world[:, :3, 3], size=float(np.median([r["size"] for r in rs])),
            appearance=seen.get(track_id)))
    times = [f.t for f in video.frames]
    span = times[-1] - times[0] if len(times) > 1 else 0.0
    fps = (len(times) - 1) / span if span > 0 else video.fps  # the sampled frames' rate
    return StitchInput(tracklets, float(fps), track_run.run_id, str(runs[0][0]),
                       tuple(warnings))


def _appearances(video: reads.VideoRecord, by_track: dict[int, list[dict]], k: int
                 ) -> dict[int, np.ndarray | None]:
    """Each track's appearance (2, 2): the median descriptor of its first ``k`` masks,
    then of its last; None where either end has no usable mask."""
    wanted: dict[int, list[tuple[int, str]]] = {}  # frame -> (track, rle)
    for track_id, rs in by_track.items():
        for r in {id(r): r for r in rs[:k] + rs[-k:]}.values():
            wanted.setdefault(r["frame"], []).append((track_id, r["rle"]))
    size = [video.height, video.width]
    described: dict[tuple[int, int], np.ndarray | None] = {}
    frames = [f for f in video.frames if f.frame in wanted]
    for decoded in read_frames(video.path, frames):
        for track_id, counts in wanted[decoded.frame]:
            described[(track_id, decoded.frame)] = colour_descriptor(
                decoded.rgb, {"size": size, "counts": counts})
    out: dict[int, np.ndarray | None] = {}
    for track_id, rs in by_track.items():
        ends = []
        for part in (rs[:k], rs[-k:]):
            found = [d for r in part if (d := described.get((track_id, r["frame"]))) is not None]
            ends.append(np.median(found, axis=0) if found else None)
        out[track_id] = None if any(e is None for e in ends) else np.stack(ends)
    return out


def parted(session: Session, video_id: str) -> set[tuple[int, int]]:
    """(track, new track) of every split since the video's latest tracking run: a
    person's, or the undo of a merge. The stitching does not join them again."""
    rows = session.rows("""
        SELECT payload ->> 'track_id' AS track, payload ->> 'new_track_id' AS new
        FROM events WHERE event_type = 'TrackSplit' AND payload ->> 'video_id' = ?
        AND global_position > coalesce((SELECT max(global_position) FROM rt_runs
                                         WHERE video_id = ? AND stage = 'track'), 0)""",
                        [video_id, video_id])
    return {(int(r["track"]), int(r["new"])) for r in rows}


def would_change(opened: Store, video_id: str, kept: int, merged: int) -> tuple[int, ...]:
    """Frames whose box merging ``merged`` into ``kept`` would change or add (the edit
    service's rule, `merge_changes`): a person's full keyframes interpolate across the
    join. The stitching makes no such link."""
    rows, table = store_reads(opened)
    plan = plan_merge(box_frames(rows, video_id, kept), box_frames(rows, video_id, merged),
                      "kept")
    states = [dataclasses.replace(track_state(rows, table, video_id, t), dims=None)
              for t in (kept, merged)]
    return merge_changes(*states, plan)


def stitch_video(store: SessionLike, video_id: str, config: StitchConfig | None = None, *,
                 dry_run: bool = False) -> StitchResult:
    """Link the video's fitted tracks across gaps and append each link as a merge, with a
    `StitchingRan` recording the settings, in one batch (``dry_run``: append nothing).
    Tracks a person split apart, or whose merge was undone, are not linked again."""
    session = as_session(store)
    config = config or StitchConfig()
    with session.reading() as opened:
        given = stitch_input(session, video_id, config)
        warnings = list(given.warnings)
        versions = {t.track_id: session.stream_version(track_stream(video_id, t.track_id))
                    for t in given.tracklets}
        found = stitch(given.tracklets, given.fps, config, exclude=parted(session, video_id))
        kept_links = []
        for link in found:
            changed = would_change(opened, video_id, link.kept, link.merged)
            if changed:
                warnings.append(
                    f"track {link.merged} looks like track {link.kept} after a gap, but "
                    f"joining them would change boxes at frames {number_ranges(changed)} "
                    "(their full keyframes interpolate across it); not linked")
            else:
                kept_links.append(link)
    links = chains(kept_links)
    if dry_run:
        return StitchResult(video_id, "", len(given.tracklets), tuple(links),
                            warnings=tuple(warnings))
    run_id = str(uuid7())
    actor = stage_actor("stitch")
    batches = []
    by_kept: dict[int, list[Link]] = {}
    for link in links:
        by_kept.setdefault(link.kept, []).append(link)
    for kept, group in by_kept.items():
        batches.append(AppendBatch(
            stream_id=track_stream(video_id, kept), expected_version=versions[kept],
            events=[TracksMerged(video_id=video_id, track_id=kept,
                                 merged_track_id=link.merged, prefer="kept",
                                 evidence=link.evidence
                                 ).to_new_event(actor=actor, correlation_id=run_id)
                    for link in group]))
        # A merged track's stream must not have moved since it was read either.
        batches += [AppendBatch(stream_id=track_stream(video_id, link.merged),
                                expected_version=versions[link.merged], events=[])
                    for link in group]
    batches.append(AppendBatch(stream_id=video_stream(video_id), events=[StitchingRan(
        video_id=video_id, run_id=run_id, track_run_id=given.track_run_id,
        fit_run_id=given.fit_run_id, settings=config.to_dict(),
        n_tracks=len(given.tracklets), n_links=len(links)
        ).to_new_event(actor=actor, correlation_id=run_id)]))
    outcome = session.append(batches)
    return StitchResult(video_id, run_id, len(given.tracklets), tuple(links),
                        outcome.segment, outcome.held_by, tuple(warnings))
