"""The V views: ``face_visibility``, ``coverage``, ``face_summary``, ``exemplars``,
``frame_viewpoints``, ``viewpoint_suggestions`` and ``viewpoint_runs``.

A viewpoint run appends one ``ViewpointsScored`` per track and a ``ViewpointsRan``, in one
batch; the views show the latest run of each video (its first event clears the video's
rows of earlier runs). ``viewpoint_runs`` keeps every run with the log position it read
the boxes at.

The views are stale once a video's boxes change after the run read them (an edit, a
label, a review, a merge or split, a new fit): an edit of one animal moves the occlusion
of the others, so staleness is per video. The projector also reads the events that
change boxes, only to record the first such position after each run
(``viewpoint_runs.boxes_changed_at``; for edits made while the run computed, the latest of
them) and to set ``coverage.stale``; `stale_videos` lists them for the commands that read
these views.
"""

from __future__ import annotations

from typing import Any

import duckdb
import orjson
import pyarrow as pa

from store import registered
from wildlift.viewpoint.visibility import VIEW_FACES
from wildlift.views.annotate import AnnotateProjector
from wildlift.views.base import VideoProjector

_PER_FACE = ("c", "max_q", "mean_e", "best_frame", "worst_frame")
_RUN_TABLES = ("face_visibility", "coverage", "face_summary", "exemplars", "frame_viewpoints",
               "viewpoint_suggestions")
"""The tables that hold one viewpoint run's rows per video."""
VIEWPOINT_VIEWS = (*_RUN_TABLES, "viewpoint_runs")
"""The views a viewpoint run fills: stale together once the video's boxes change."""

BOX_EVENTS = AnnotateProjector.event_types
"""The events that change a video's boxes or face labels, which a viewpoint run reads."""


class ViewpointProjector(VideoProjector):
    name = "viewpoint"
    version = 3
    tables = (*_RUN_TABLES, "viewpoint_runs", "box_changes")
    event_types = ("ViewpointsScored", "ViewpointsRan", *BOX_EVENTS)

    def create(self, con: duckdb.DuckDBPyConnection) -> None:
        key = "video_id VARCHAR NOT NULL, track_id BIGINT NOT NULL"
        con.execute(f"""CREATE TABLE face_visibility ({key}, frame BIGINT NOT NULL,
            face VARCHAR NOT NULL, visible BOOLEAN, cos_view DOUBLE, v DOUBLE, a DOUBLE,
            d DOUBLE, r DOUBLE, q DOUBLE, occlusion_pct DOUBLE, e DOUBLE, grade VARCHAR,
            occluder_track_id BIGINT, run_id VARCHAR)""")
        faces = ", ".join(f"c_{f} DOUBLE" for f in VIEW_FACES)
        con.execute(f"""CREATE TABLE coverage ({key}, {faces}, diversity DOUBLE,
            n_covered BIGINT, grade VARCHAR, covered VARCHAR[], never_seen VARCHAR[],
            consistently_occluded VARCHAR[], mean_e DOUBLE, hard_to_photograph BOOLEAN,
            primary_occluder BIGINT, n_frames BIGINT, run_id VARCHAR, stale BOOLEAN)""")
        con.execute(f"""CREATE TABLE face_summary ({key}, face VARCHAR, coverage DOUBLE,
            max_q DOUBLE, mean_e DOUBLE, best_frame BIGINT, worst_frame BIGINT,
            covered BOOLEAN, never_seen BOOLEAN, consistently_occluded BOOLEAN,
            run_id VARCHAR)""")
        con.execute(f"""CREATE TABLE exemplars ({key}, face VARCHAR, rank BIGINT,
            frame BIGINT, q DOUBLE, e DOUBLE, run_id VARCHAR)""")
        con.execute(f"""CREATE TABLE frame_viewpoints ({key}, frame BIGINT,
            azimuth_deg DOUBLE, elevation_deg DOUBLE, wildbook VARCHAR,
            dominant_face VARCHAR, occlusion_pct DOUBLE, mask_overlap_pct DOUBLE,
            discrepancy_pct DOUBLE, run_id VARCHAR)""")
        con.execute(f"""CREATE TABLE viewpoint_suggestions ({key}, face VARCHAR,
            reason VARCHAR, frame BIGINT, azimuth_deg DOUBLE, elevation_deg DOUBLE,
            dx DOUBLE, dy DOUBLE, dz DOUBLE, bearing_deg DOUBLE, elevation_world_deg DOUBLE,
            run_id VARCHAR)""")
        con.execute("""CREATE TABLE viewpoint_runs (video_id VARCHAR NOT NULL,
            run_id VARCHAR, settings VARCHAR, as_of_position BIGINT, n_tracks BIGINT,
            n_frames BIGINT, global_position BIGINT, recorded_at TIMESTAMPTZ,
            boxes_changed_at BIGINT)""")
        # The last position that changed each video's boxes (an internal input), and
        # whether a viewpoint run or coverage may have been made since (`fresh`).
        con.execute("""CREATE TABLE box_changes (video_id VARCHAR PRIMARY KEY,
            position BIGINT, fresh BOOLEAN)""")

    def tables_changed(self, event_types: set[str]) -> tuple[str, ...]:
        if event_types <= set(BOX_EVENTS):
            return ("box_changes", "viewpoint_runs", "coverage")
        return self.tables

    def apply(self, con: duckdb.DuckDBPyConnection, events: pa.Table) -> None:
        columns = {name: events.column(name).to_pylist()
                   for name in ("event_type", "global_position", "recorded_at", "payload",
                                "stream_id")}
        # A run of box events changes each video once: from its first to its last.
        changes: dict[str, list[int]] = {}
        for i, event_type in enumerate(columns["event_type"]):
            position = columns["global_position"][i]
            if event_type in BOX_EVENTS:
                # Box events are on video:<id> or track:<id>:<track>: no payload to parse.
                video = columns["stream_id"][i].split(":")[1]
                changes.setdefault(video, [position, position])[1] = position
                continue
            for video, (first, last) in changes.items():
                _boxes_changed(con, video, first, last)
            changes.clear()
            p = orjson.loads(columns["payload"][i])
            if event_type == "ViewpointsRan":
                changed = con.execute("SELECT position FROM box_changes WHERE video_id = ? "
                                      "AND position > ?", [p["video_id"],
                                                           p["as_of_position"]]).fetchall()
                con.execute("INSERT INTO viewpoint_runs VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", [
                    p["video_id"], p["run_id"], orjson.dumps(p["settings"]).decode(),
                    p["as_of_position"], p["n_tracks"], p["n_frames"], position,
                    columns["recorded_at"][i], changed[0][0] if changed else None])
                con.execute("UPDATE coverage SET stale = ? WHERE video_id = ?",
                            [bool(changed), p["video_id"]])
                if not changed:
                    _made_fresh(con, p["video_id"])
            else:
                _scored(con, p)
                _made_fresh(con, p["video_id"])
        for video, (first, last) in changes.items():
            _boxes_changed(con, video, first, last)


def _boxes_changed(con: duckdb.DuckDBPyConnection, video: str, first: int, last: int) -> None:
    """The video's boxes changed at positions ``first`` to ``last``."""
    # One statement in the usual case: during annotation the video is already stale, and
    # only the position moves (statements, not rows, are what an edit pays for).
    known = con.execute("UPDATE box_changes SET position = ? WHERE video_id = ? RETURNING fresh",
                        [last, video]).fetchall()
    if not known:  # a run or coverage would have made the row
        con.execute("INSERT INTO box_changes VALUES (?, ?, FALSE)", [video, last])
    elif known[0][0]:  # the first change after a run is the one that makes it stale
        con.execute("UPDATE viewpoint_runs SET boxes_changed_at = ? WHERE video_id = ? AND "
                    "boxes_changed_at IS NULL", [first, video])
        con.execute("UPDATE coverage SET stale = TRUE WHERE video_id = ? AND NOT stale", [video])
        con.execute("UPDATE box_changes SET fresh = FALSE WHERE video_id = ?", [video])


def _made_fresh(con: duckdb.DuckDBPyConnection, video: str) -> None:
    """The video has a viewpoint run or coverage newer than its boxes' last change."""
    con.execute("INSERT INTO box_changes VALUES (?, NULL, TRUE) ON CONFLICT DO UPDATE SET "
                "fresh = TRUE", [video])


def stale_videos(opened: Any) -> list[dict[str, Any]]:
    """The videos whose latest viewpoint run is older than a change of their boxes:
    ``{video_id, as_of_position, boxes_changed_at}`` each, by video."""
    return opened.query("""
        SELECT video_id, as_of_position, boxes_changed_at FROM viewpoint_runs
        QUALIFY row_number() OVER (PARTITION BY video_id ORDER BY global_position DESC) = 1
            AND boxes_changed_at IS NOT NULL
        ORDER BY video_id""").to_pylist()


def _insert(con: duckdb.DuckDBPyConnection, table: str, rows: dict[str, list[Any]]) -> None:
    batch = pa.table(rows)
    if batch.num_rows:
        with registered(con, "_viewpoint_batch", batch):
            names = ", ".join(f'"{c}"' for c in batch.column_names)
            con.execute(f"INSERT INTO {table} ({names}) SELECT {names} FROM _viewpoint_batch")


def _scored(con: duckdb.DuckDBPyConnection, p: dict[str, Any]) -> None:
    video, run, track = p["video_id"], p["run_id"], p["track_id"]
    for table in _RUN_TABLES:
        con.execute(f"DELETE FROM {table} WHERE video_id = ? AND (run_id <> ? OR track_id = ?)",
                    [video, run, track])
    frames = p["frames"]
    t = len(frames)
    faces = p["faces"]
    n = t * len(VIEW_FACES)
    per_face = {k: [x for f in VIEW_FACES for x in faces[f][k]] for k in faces[VIEW_FACES[0]]}
    _insert(con, "face_visibility", {
        "video_id": [video] * n, "track_id": [track] * n, "frame": frames * len(VIEW_FACES),
        "face": [f for f in VIEW_FACES for _ in range(t)],
        "visible": per_face["visible"],
        **{k: pa.array(per_face[k], pa.float64())
           for k in ("cos_view", "v", "a", "d", "r", "q", "occlusion_pct", "e")},
        "grade": per_face["grade"],
        "occluder_track_id": pa.array(per_face["occluder"], pa.int64()),
        "run_id": [run] * n})
    s = p["summary"]
    con.execute(f"""INSERT INTO coverage VALUES (?, ?, {', '.join('?' * len(VIEW_FACES))},
        ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)""", [
        video, track, *s["coverage"], s["diversity"], s["n_covered"], s["grade"],
        s["covered"], s["never_seen"], s["consistently_occluded"], s["mean_e_visible"],
        s["hard_to_photograph"], s["primary_occluder"], t, run, False])
    k = len(VIEW_FACES)
    _insert(con, "face_summary", {
        "video_id": [video] * k, "track_id": [track] * k, "face": list(VIEW_FACES),
        "coverage": pa.array(s["coverage"], pa.float64()),
        "max_q": pa.array(s["max_q"], pa.float64()),
        "mean_e": pa.array(s["mean_e"], pa.float64()),
        "best_frame": pa.array(s["best_frame"], pa.int64()),
        "worst_frame": pa.array(s["worst_frame"], pa.int64()),
        "covered": [f in s["covered"] for f in VIEW_FACES],
        "never_seen": [f in s["never_seen"] for f in VIEW_FACES],
        "consistently_occluded": [f in s["consistently_occluded"] for f in VIEW_FACES],
        "run_id": [run] * k})
    ex = [(f, rank, e) for f in VIEW_FACES for rank, e in enumerate(p["exemplars"][f], 1)]
    _insert(con, "exemplars", {
        "video_id": [video] * len(ex), "track_id": [track] * len(ex),
        "face": [f for f, _, _ in ex], "rank": pa.array([r for _, r, _ in ex], pa.int64()),
        "frame": pa.array([e["frame"] for _, _, e in ex], pa.int64()),
        "q": pa.array([e["q"] for _, _, e in ex], pa.float64()),
        "e": pa.array([e["e"] for _, _, e in ex], pa.float64()), "run_id": [run] * len(ex)})
    views = p["views"]
    occ, overlap = views["occlusion_pct"], views["mask_overlap_pct"]
    _insert(con, "frame_viewpoints", {
        "video_id": [video] * t, "track_id": [track] * t, "frame": frames,
        "azimuth_deg": pa.array(views["azimuth_deg"], pa.float64()),
        "elevation_deg": pa.array(views["elevation_deg"], pa.float64()),
        "wildbook": pa.array(views["wildbook"], pa.string()),
        "dominant_face": pa.array(views["dominant_face"], pa.string()),
        "occlusion_pct": pa.array(occ, pa.float64()),
        "mask_overlap_pct": pa.array(overlap, pa.float64()),
        "discrepancy_pct": pa.array([None if a is None or b is None else a - b
                                     for a, b in zip(occ, overlap, strict=True)], pa.float64()),
        "run_id": [run] * t})
    sg = p["suggestions"]
    _insert(con, "viewpoint_suggestions", {
        "video_id": [video] * len(sg), "track_id": [track] * len(sg),
        "face": [g["face"] for g in sg], "reason": [g["reason"] for g in sg],
        "frame": pa.array([g["frame"] for g in sg], pa.int64()),
        "azimuth_deg": pa.array([g["azimuth_deg"] for g in sg], pa.float64()),
        "elevation_deg": pa.array([g["elevation_deg"] for g in sg], pa.float64()),
        **{axis: pa.array([g["direction_world"][i] for g in sg], pa.float64())
           for i, axis in enumerate(("dx", "dy", "dz"))},
        "bearing_deg": pa.array([g["bearing_deg"] for g in sg], pa.float64()),
        "elevation_world_deg": pa.array([g["elevation_world_deg"] for g in sg], pa.float64()),
        "run_id": [run] * len(sg)})
