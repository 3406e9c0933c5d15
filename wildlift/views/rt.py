"""The RT views: ``videos``, ``frames``, ``detections``, ``tracklets`` and ``rt_runs``.

Each shows a video's latest run of each stage: a new segmentation run replaces the
video's detections (and clears their tracks), a new tracking run replaces the track
columns and the tracklets, a new reconstruction run replaces the frames' cameras.
``rt_runs`` keeps every run with its settings, for the audit.

Events are folded in log order, one run of same-typed events at a time, so that a
re-ingest between two runs in one batch lands where it happened.
"""

from __future__ import annotations

from collections.abc import Callable
from itertools import groupby
from typing import Any

import duckdb
import orjson
import pyarrow as pa

from store import registered
from wildlift.views.base import VideoProjector

_F64_LIST = pa.list_(pa.float64())
_TELEMETRY_COLUMNS = ("lat", "lon", "rel_alt", "abs_alt", "focal_len", "dzoom_ratio",
                      "gimbal_pitch", "gimbal_roll", "gimbal_yaw", "drone_pitch", "drone_roll",
                      "drone_yaw")

Row = tuple[int, Any, dict[str, Any]]  # (global position, recorded_at, payload)


class RtProjector(VideoProjector):
    name = "rt"
    version = 2
    tables = ("videos", "frames", "detections", "tracklets", "rt_runs")
    event_types = ("VideoRegistered", "TelemetryMatched", "FrameReconstructed",
                   "ReconstructionRan", "DetectionsRecorded", "SegmentationRan",
                   "FrameTracked", "TrackingRan")

    def create(self, con: duckdb.DuckDBPyConnection) -> None:
        con.execute("""CREATE TABLE videos (
            video_id VARCHAR NOT NULL, path VARCHAR, sha256 VARCHAR, fps DOUBLE,
            n_frames BIGINT, width BIGINT, height BIGINT, duration_s DOUBLE,
            sample_fps DOUBLE, n_sampled BIGINT, species_prompt VARCHAR,
            telemetry_source VARCHAR, telemetry_family VARCHAR,
            registered_position BIGINT, registered_at TIMESTAMPTZ)""")
        telemetry = ", ".join(f"{c} DOUBLE" for c in _TELEMETRY_COLUMNS)
        con.execute(f"""CREATE TABLE frames (
            video_id VARCHAR NOT NULL, frame BIGINT NOT NULL, source_frame BIGINT,
            t DOUBLE, local_time TIMESTAMP, {telemetry}, cam2world DOUBLE[], K DOUBLE[],
            model_width BIGINT, model_height BIGINT, depth_artifact VARCHAR,
            recon_run_id VARCHAR)""")
        con.execute("""CREATE TABLE detections (
            video_id VARCHAR NOT NULL, frame BIGINT NOT NULL, det_id BIGINT NOT NULL,
            class VARCHAR, score DOUBLE, x1 DOUBLE, y1 DOUBLE, x2 DOUBLE, y2 DOUBLE,
            rle VARCHAR, n_raw BIGINT, n_points BIGINT, centroid_x DOUBLE, centroid_y DOUBLE,
            centroid_z DOUBLE, dropped VARCHAR, track_id BIGINT, reidentified BOOLEAN,
            seg_run_id VARCHAR, track_run_id VARCHAR)""")
        con.execute("""CREATE TABLE tracklets (
            video_id VARCHAR NOT NULL, track_id BIGINT NOT NULL, class VARCHAR,
            first_frame BIGINT, last_frame BIGINT, n_frames BIGINT, n_reidentified BIGINT,
            track_run_id VARCHAR)""")
        con.execute("""CREATE TABLE rt_runs (
            video_id VARCHAR NOT NULL, stage VARCHAR NOT NULL, run_id VARCHAR NOT NULL,
            backend VARCHAR, settings VARCHAR, n_frames BIGINT, global_position BIGINT,
            recorded_at TIMESTAMPTZ)""")

    def apply(self, con: duckdb.DuckDBPyConnection, events: pa.Table) -> None:
        types = events.column("event_type").to_pylist()
        rows = list(zip(events.column("global_position").to_pylist(),
                        events.column("recorded_at").to_pylist(),
                        (orjson.loads(p) for p in events.column("payload").to_pylist()),
                        strict=True))
        handlers: dict[str, Callable[[duckdb.DuckDBPyConnection, list[Row]], None]] = {
            "VideoRegistered": _registered,
            "TelemetryMatched": _telemetry,
            "FrameReconstructed": _reconstructed,
            "ReconstructionRan": lambda c, r: _runs(c, r, "reconstruct"),
            "DetectionsRecorded": _detections,
            "SegmentationRan": lambda c, r: _runs(c, r, "segment"),
            "FrameTracked": _tracked,
            "TrackingRan": lambda c, r: _runs(c, r, "track"),
        }
        index = 0
        for event_type, group in groupby(types):
            n = sum(1 for _ in group)
            handlers[event_type](con, rows[index:index + n])
            index += n


def _insert(con: duckdb.DuckDBPyConnection, table: str, data: pa.Table) -> None:
    with registered(con, "_rt_batch", data):
        columns = ", ".join(data.column_names)
        con.execute(f"INSERT INTO {table} ({columns}) SELECT {columns} FROM _rt_batch")


def _last_run_per_video(rows: list[Row]) -> dict[str, str]:
    """The run each video's rows end on (a later run in the same batch wins)."""
    return {payload["video_id"]: payload["run_id"] for _, _, payload in rows}


def _registered(con: duckdb.DuckDBPyConnection, rows: list[Row]) -> None:
    for position, recorded_at, p in rows:
        video = p["video_id"]
        for table in ("videos", "frames", "detections", "tracklets"):
            con.execute(f"DELETE FROM {table} WHERE video_id = ?", [video])
        _insert(con, "videos", pa.table({
            "video_id": [video], "path": [p["path"]], "sha256": [p["sha256"]],
            "fps": [p["fps"]], "n_frames": [p["n_frames"]], "width": [p["width"]],
            "height": [p["height"]], "duration_s": [p["duration_s"]],
            "sample_fps": [p["sample_fps"]], "n_sampled": [len(p["frames"])],
            "species_prompt": [", ".join(p["species_prompt"])],
            "registered_position": [position], "registered_at": [recorded_at]}))
        frames = p["frames"]
        _insert(con, "frames", pa.table({
            "video_id": [video] * len(frames),
            "frame": [f["frame"] for f in frames],
            "source_frame": [f["source_frame"] for f in frames],
            "t": [float(f["t"]) for f in frames]}))


def _telemetry(con: duckdb.DuckDBPyConnection, rows: list[Row]) -> None:
    for _, _, p in rows:
        frames = p["frames"]
        data = {"video_id": [p["video_id"]] * len(frames), "frame": [f["frame"] for f in frames]}
        for column in _TELEMETRY_COLUMNS:
            data[column] = pa.array([f.get(column) for f in frames], type=pa.float64())
        data["local_time"] = pa.array([f.get("timestamp") for f in frames], type=pa.string())
        sets = ", ".join(f"{c} = b.{c}" for c in (*_TELEMETRY_COLUMNS, "local_time"))
        with registered(con, "_rt_batch", pa.table(data)):
            con.execute(f"""UPDATE frames SET {sets} FROM _rt_batch b
                WHERE frames.video_id = b.video_id AND frames.frame = b.frame""")
        con.execute("UPDATE videos SET telemetry_source = ?, telemetry_family = ? "
                    "WHERE video_id = ?", [p["source"], p["family"], p["video_id"]])


def _reconstructed(con: duckdb.DuckDBPyConnection, rows: list[Row]) -> None:
    for video, run in _last_run_per_video(rows).items():
        con.execute("""UPDATE frames SET cam2world = NULL, K = NULL, model_width = NULL,
            model_height = NULL, depth_artifact = NULL, recon_run_id = NULL
            WHERE video_id = ? AND recon_run_id IS DISTINCT FROM ?""", [video, run])
        mine = [p for _, _, p in rows if p["video_id"] == video and p["run_id"] == run]
        data = pa.table({
            "video_id": [video] * len(mine), "frame": [p["frame"] for p in mine],
            "cam2world": pa.array([p["cam2world"] for p in mine], type=_F64_LIST),
            "K": pa.array([p["K"] for p in mine], type=_F64_LIST),
            "model_width": [p["model_size"][0] for p in mine],
            "model_height": [p["model_size"][1] for p in mine],
            "depth_artifact": [p["artifact"]["artifact"] for p in mine],
            "recon_run_id": [run] * len(mine)})
        with registered(con, "_rt_batch", data):
            con.execute("""UPDATE frames SET cam2world = b.cam2world, K = b.K,
                model_width = b.model_width, model_height = b.model_height,
                depth_artifact = b.depth_artifact, recon_run_id = b.recon_run_id
                FROM _rt_batch b WHERE frames.video_id = b.video_id AND frames.frame = b.frame""")


def _runs(con: duckdb.DuckDBPyConnection, rows: list[Row], stage: str) -> None:
    _insert(con, "rt_runs", pa.table({
        "video_id": [p["video_id"] for _, _, p in rows],
        "stage": [stage] * len(rows),
        "run_id": [p["run_id"] for _, _, p in rows],
        "backend": [p.get("backend", "lift+kalman") for _, _, p in rows],
        "settings": [orjson.dumps(p.get("settings") or {"lift": p.get("lift"),
                                                        "tracker": p.get("tracker")}).decode()
                     for _, _, p in rows],
        "n_frames": pa.array([p.get("n_frames") for _, _, p in rows], type=pa.int64()),
        "global_position": [position for position, _, _ in rows],
        "recorded_at": [recorded_at for _, recorded_at, _ in rows]}))


def _detections(con: duckdb.DuckDBPyConnection, rows: list[Row]) -> None:
    for video, run in _last_run_per_video(rows).items():
        older = con.execute("SELECT count(*) FROM detections WHERE video_id = ? AND "
                            "seg_run_id <> ?", [video, run]).fetchall()[0][0]
        if older:
            # A new segmentation: the old masks and the tracks built on them go.
            con.execute("DELETE FROM detections WHERE video_id = ? AND seg_run_id <> ?",
                        [video, run])
            con.execute("DELETE FROM tracklets WHERE video_id = ?", [video])
        cols: dict[str, list] = {k: [] for k in ("frame", "det_id", "class", "score", "x1", "y1",
                                                  "x2", "y2", "rle")}
        for _, _, p in rows:
            if p["video_id"] != video or p["run_id"] != run:
                continue
            for d in p["detections"]:
                cols["frame"].append(p["frame"])
                cols["det_id"].append(d["det_id"])
                cols["class"].append(d["class_name"])
                cols["score"].append(float(d["score"]))
                for key, value in zip(("x1", "y1", "x2", "y2"), d["bbox"], strict=True):
                    cols[key].append(float(value))
                cols["rle"].append(d["rle"]["counts"])
        n = len(cols["frame"])
        _insert(con, "detections", pa.table({"video_id": [video] * n, **cols,
                                            "seg_run_id": [run] * n}))


def _tracked(con: duckdb.DuckDBPyConnection, rows: list[Row]) -> None:
    for video, run in _last_run_per_video(rows).items():
        mine = [p for _, _, p in rows if p["video_id"] == video and p["run_id"] == run]
        seg_run = mine[0]["seg_run_id"]
        con.execute("""UPDATE detections SET n_raw = NULL, n_points = NULL, centroid_x = NULL,
            centroid_y = NULL, centroid_z = NULL, dropped = NULL, track_id = NULL,
            reidentified = NULL, track_run_id = NULL
            WHERE video_id = ? AND track_run_id IS DISTINCT FROM ?""", [video, run])
        cols: dict[str, list] = {k: [] for k in ("frame", "det_id", "n_raw", "n_points",
                                                  "centroid_x", "centroid_y", "centroid_z",
                                                  "dropped", "track_id", "reidentified")}
        for p in mine:
            for d in p["detections"]:
                centroid = d.get("centroid") or [None, None, None]
                cols["frame"].append(p["frame"])
                cols["det_id"].append(d["det_id"])
                cols["n_raw"].append(d["n_raw"])
                cols["n_points"].append(d["n_points"])
                for axis, value in zip("xyz", centroid, strict=True):
                    cols[f"centroid_{axis}"].append(value)
                cols["dropped"].append(d.get("dropped"))
                cols["track_id"].append(d.get("track_id"))
                cols["reidentified"].append(bool(d["reidentified"]))
        n = len(cols["frame"])
        data = pa.table({
            "video_id": [video] * n, "frame": cols["frame"], "det_id": cols["det_id"],
            "n_raw": cols["n_raw"], "n_points": cols["n_points"],
            "centroid_x": pa.array(cols["centroid_x"], pa.float64()),
            "centroid_y": pa.array(cols["centroid_y"], pa.float64()),
            "centroid_z": pa.array(cols["centroid_z"], pa.float64()),
            "dropped": pa.array(cols["dropped"], pa.string()),
            "track_id": pa.array(cols["track_id"], pa.int64()),
            "reidentified": cols["reidentified"], "seg_run_id": [seg_run] * n,
            "track_run_id": [run] * n})
        with registered(con, "_rt_batch", data):
            # A tracking run of an older segmentation run does not touch today's detections.
            con.execute("""UPDATE detections SET n_raw = b.n_raw, n_points = b.n_points,
                centroid_x = b.centroid_x, centroid_y = b.centroid_y, centroid_z = b.centroid_z,
                dropped = b.dropped, track_id = b.track_id, reidentified = b.reidentified,
                track_run_id = b.track_run_id
                FROM _rt_batch b WHERE detections.video_id = b.video_id
                AND detections.frame = b.frame AND detections.det_id = b.det_id
                AND detections.seg_run_id = b.seg_run_id""")
        con.execute("DELETE FROM tracklets WHERE video_id = ?", [video])
        con.execute("""INSERT INTO tracklets
            SELECT video_id, track_id, mode(class), min(frame), max(frame), count(*),
                   count(*) FILTER (WHERE reidentified), any_value(track_run_id)
            FROM detections WHERE video_id = ? AND track_id IS NOT NULL
            GROUP BY video_id, track_id""", [video])
