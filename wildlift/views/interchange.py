"""The views of imported tracks (`TracksImported`): ``imported_tracks``, one row per
detection of ours one of their boxes matched, and ``track_imports``, one row per import
and track of theirs. Imports are kept, each under its ``import_id``."""

from __future__ import annotations

import duckdb
import orjson
import pyarrow as pa

from store import registered
from wildlift.views.base import VideoProjector


class InterchangeProjector(VideoProjector):
    name = "interchange"
    version = 1
    tables = ("imported_tracks", "track_imports")
    event_types = ("TracksImported",)

    def create(self, con: duckdb.DuckDBPyConnection) -> None:
        con.execute(
            """CREATE TABLE imported_tracks (
                video_id VARCHAR NOT NULL,
                import_id VARCHAR NOT NULL,
                frame BIGINT NOT NULL,
                det_id BIGINT NOT NULL,
                cvat_track_id BIGINT NOT NULL,
                label VARCHAR NOT NULL,
                iou DOUBLE NOT NULL,
                global_position BIGINT NOT NULL
            )"""
        )
        con.execute(
            """CREATE TABLE track_imports (
                video_id VARCHAR NOT NULL,
                import_id VARCHAR NOT NULL,
                file VARCHAR NOT NULL,
                sha256 VARCHAR NOT NULL,
                convention VARCHAR NOT NULL,
                min_iou DOUBLE NOT NULL,
                seg_run_id VARCHAR NOT NULL,
                cvat_track_id BIGINT NOT NULL,
                label VARCHAR NOT NULL,
                n_boxes BIGINT NOT NULL,
                n_unmatched BIGINT NOT NULL,
                global_position BIGINT NOT NULL,
                recorded_at TIMESTAMPTZ NOT NULL
            )"""
        )

    def apply(self, con: duckdb.DuckDBPyConnection, events: pa.Table) -> None:
        matches: dict[str, list] = {k: [] for k in (
            "video_id", "import_id", "frame", "det_id", "cvat_track_id", "label", "iou",
            "global_position")}
        tracks: dict[str, list] = {k: [] for k in (
            "video_id", "import_id", "file", "sha256", "convention", "min_iou", "seg_run_id",
            "cvat_track_id", "label", "n_boxes", "n_unmatched", "global_position",
            "recorded_at")}
        for event_type, position, when, payload in zip(
                events.column("event_type").to_pylist(),
                events.column("global_position").to_pylist(),
                events.column("recorded_at").to_pylist(),
                events.column("payload").to_pylist(), strict=True):
            if event_type != "TracksImported":
                continue
            p = orjson.loads(payload)
            labels = {t["cvat_track_id"]: t["label"] for t in p["tracks"]}
            for m in p["matches"]:
                for key, value in (("video_id", p["video_id"]), ("import_id", p["import_id"]),
                                   ("frame", m["frame"]), ("det_id", m["det_id"]),
                                   ("cvat_track_id", m["cvat_track_id"]),
                                   ("label", labels[m["cvat_track_id"]]), ("iou", m["iou"]),
                                   ("global_position", position)):
                    matches[key].append(value)
            for t in p["tracks"]:
                for key in ("video_id", "import_id", "file", "sha256", "convention",
                            "min_iou", "seg_run_id"):
                    tracks[key].append(p[key])
                for key in ("cvat_track_id", "label", "n_boxes", "n_unmatched"):
                    tracks[key].append(t[key])
                tracks["global_position"].append(position)
                tracks["recorded_at"].append(when)
        for table, columns in (("imported_tracks", matches), ("track_imports", tracks)):
            if not columns["video_id"]:
                continue
            data = pa.table({k: pa.array(v) for k, v in columns.items()})
            with registered(con, "_interchange_batch", data):
                names = ", ".join(columns)
                con.execute(f"INSERT INTO {table} ({names}) SELECT {names} "
                            "FROM _interchange_batch")
