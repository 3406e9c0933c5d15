"""``wildlift export catalog``: every user-facing view as Parquet, with a DuckDB file of views
over it and a JSON catalog, in one folder that can be copied to another machine.

Layout of ``out_dir``::

    <view>/video_id=<id>/part-0.parquet   one file per video (Hive partitioning); the
                                          video_id column lives in the folder name only
    <view>/part-0.parquet                 a view without rows (no partition to name),
                                          every column in the file
    catalog.duckdb                        one DuckDB VIEW per exported view, and
                                          catalog_selection (one row: the selection)
    catalog.json                          tables, row counts, columns with types and
                                          descriptions, the store's log position, the
                                          selection

Exported views (``EXPORTED_TABLES``): every table of every projector except the annotate
projector's inputs (``INTERNAL_TABLES``: box_fits, box_edits, keyframes, face_keys, reviews,
track_ids), which the ``boxes``, ``face_labels`` and ``history`` views already resolve.
Rows are the views as they are, rejected boxes included (``boxes.reviewed``). Rows are
sorted by video_id, track_id, frame, face, rank, det_id, stage, global_position (those a
view has), then by every other column; files are zstd-compressed and carry no time of
export, so the same store gives the same Parquet bytes and the same ``catalog.json``.

Selection. ``--video`` keeps those videos' rows of every view. ``--where`` (a SQL predicate
over ``boxes b`` and ``face_visibility fv``) and ``--only-reviewed`` select boxes exactly as
the other exports do (a box any of whose face rows matches; never a rejected box), and a
filtered catalog holds what a training set of those boxes needs, by `SELECTION_RULES`:
the selected boxes' rows of the per-box views (all five faces of a box, not only the face
the predicate named; its labels, viewpoint, exemplar rows and history), their tracks' rows
of the per-track views (summaries of the whole track, as the viewpoint run computed them),
the tracker tracks they were fitted to (``tracklets``), their frames and *every* detection
of those frames (the animals a training set must not call background are among them),
and the videos they are in with those videos' runs and notes. History rows carry the
track id of their time, so a box's history from before a merge or split is not kept.
``catalog.json`` records the selection (``selection.filtered``, the predicate, the rules),
and so does the ``catalog_selection`` view, so a filtered catalog is never taken for the
whole survey.

Paths inside ``catalog.duckdb`` are relative, and DuckDB resolves a relative path against
the process's working directory (then ``file_search_path``), never against the database
file. So either run from the catalog folder::

    cd catalog && duckdb catalog.duckdb -c "SELECT video_id, track_id, frame
        FROM face_visibility WHERE face = 'left' AND grade = 'A'"

or SET file_search_path to the folder. A view cannot do it for you: settings and variables
are not stored in a database file, and a table function's arguments may not hold the
subquery that would look up the file's own path (``duckdb_databases()``)::

    duckdb -cmd "SET file_search_path = '/data/catalog'" /data/catalog/catalog.duckdb

or, from Python, ``open_catalog(folder)``. The file is written with DuckDB's storage
compatibility set to v1.0.0 (tagged "v1.0.0+"), not DuckDB 2's default, so that older
DuckDB command lines can open it too. Polars and pyarrow read the Parquet directly::

    polars.read_parquet("catalog/boxes/**/*.parquet", hive_partitioning=True)
    pyarrow.dataset.dataset("catalog/boxes", partitioning="hive")

(give them ``video_id`` as a string type, ``hive_schema`` / ``partitioning=ds.partitioning(
pa.schema([("video_id", pa.string())]), flavor="hive")``, if video ids look like numbers;
the DuckDB views already do).
"""

from __future__ import annotations

import collections
import concurrent.futures
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

from exporters.source import (
    ExportResult,
    inside,
    known_videos,
    prepare_out_dir,
    selection_sql,
)
from wildlift.errors import ExportError, InputError
from wildlift.session import as_session
from wildlift.views import projectors

FORMAT = "wildlift-catalog"
VERSION = 2
"""2: a catalog may hold a selection (``selection`` in catalog.json)."""
DATABASE = "catalog.duckdb"
MANIFEST = "catalog.json"
PART = "part-0.parquet"
STORAGE_VERSION = "v1.0.0"
"""DuckDB storage format of ``catalog.duckdb``: the oldest DuckDB 2 can write, so any
DuckDB from 1.0 on can open the catalog."""

INTERNAL_TABLES = ("box_fits", "box_edits", "keyframes", "face_keys", "reviews", "box_changes",
                   "track_dims")
"""Projector tables that only feed other views; not exported."""

EXPORTED_TABLES = tuple(t for p in projectors() for t in p.tables if t not in INTERNAL_TABLES)
"""notes, videos, frames, detections, tracklets, rt_runs, boxes, face_labels, history,
track_lineage, video_scale, frame_scale, face_visibility, coverage, face_summary, exemplars,
frame_viewpoints, viewpoint_suggestions, viewpoint_runs, imported_tracks, track_imports."""

SELECTION_VIEW = "catalog_selection"

SELECTION_RULES: dict[str, str] = {
    **dict.fromkeys(("boxes", "face_labels", "face_visibility", "frame_viewpoints",
                     "exemplars"), "box"),
    "history": "box history",
    **dict.fromkeys(("coverage", "face_summary", "viewpoint_suggestions", "track_lineage"),
                    "track"),
    "tracklets": "tracker track",
    **dict.fromkeys(("frames", "detections", "imported_tracks", "frame_scale"), "frame"),
    **dict.fromkeys(("videos", "rt_runs", "viewpoint_runs", "notes", "video_scale",
                     "track_imports"), "video"),
}
"""Which rows of each view a filtered catalog keeps (see `RULES`)."""

RULES: dict[str, tuple[str, str]] = {
    "box": ("rows of the selected boxes (video, track, frame)",
            "(t.video_id, t.track_id, t.frame) IN (SELECT video_id, track_id, frame "
            "FROM selected)"),
    "box history": ("history rows of the selected boxes, and track events (no frame) of "
                    "their tracks",
                    "(t.video_id, t.track_id, t.frame) IN (SELECT video_id, track_id, frame "
                    "FROM selected) OR (t.frame IS NULL AND (t.video_id, t.track_id) IN "
                    "(SELECT video_id, track_id FROM selected))"),
    "track": ("rows of the selected boxes' tracks",
              "(t.video_id, t.track_id) IN (SELECT video_id, track_id FROM selected)"),
    "tracker track": ("the tracker tracks the selected boxes were fitted to "
                      "(boxes.det_track_id)",
                      "(t.video_id, t.track_id) IN (SELECT video_id, det_track_id "
                      "FROM selected)"),
    "frame": ("rows of the selected boxes' frames (every detection of those frames)",
              "(t.video_id, t.frame) IN (SELECT video_id, frame FROM selected)"),
    "video": ("rows of the videos that hold a selected box",
              "t.video_id IN (SELECT video_id FROM selected)"),
}
"""Rule name -> (what it keeps, the SQL condition over the view ``t`` and ``selected``,
the selected boxes)."""

SORT_KEY = ("video_id", "track_id", "frame", "face", "rank", "det_id", "stage",
            "global_position")
PARTITION = "video_id"
USAGE = ("Run DuckDB from this folder (duckdb catalog.duckdb), or SET file_search_path to it: "
         "the views read Parquet by paths relative to this folder, and DuckDB resolves "
         "relative paths against the working directory, then file_search_path.")

_FACE = "one of front, back, left, right, top (the animal's faces, by face_labels)"
_RUN = "the run that wrote the row"
_POS = "log position of the event"
_WHEN = "when the event was recorded (UTC)"
_GRADE = "letter grade A/B/C/F"

DESCRIPTIONS: dict[str, dict[str, str]] = {
    "*": {
        "video_id": "the video",
        "track_id": "the track (animal) within the video",
        "frame": "sampled frame index (0-based, in sampling order)",
        "run_id": _RUN,
        "global_position": _POS,
        "recorded_at": _WHEN,
        "actor": "who appended the event",
    },
    "videos": {
        "path": "the video file as ingested",
        "sha256": "SHA-256 of the video file",
        "fps": "the video's frame rate",
        "n_frames": "frames in the video (decoded)",
        "width": "frame width, pixels",
        "height": "frame height, pixels",
        "duration_s": "duration, seconds",
        "sample_fps": "rate frames were sampled at",
        "n_sampled": "sampled frames",
        "species_prompt": "the species prompt for segmentation",
        "telemetry_source": "the telemetry file matched to the frames",
        "telemetry_family": "the telemetry's format family",
        "registered_position": "log position of the ingest",
        "registered_at": "when the video was ingested (UTC)",
    },
    "frames": {
        "source_frame": "frame index in the video file",
        "t": "time from the video's start, seconds",
        "local_time": "the telemetry cue's clock: local time, no zone (AirData: UTC)",
        "lat": "latitude, degrees (telemetry)",
        "lon": "longitude, degrees (telemetry)",
        "rel_alt": "altitude above take-off, metres (telemetry)",
        "abs_alt": "altitude above sea level, metres (telemetry)",
        "focal_len": "lens focal length, 35 mm equivalent (telemetry)",
        "dzoom_ratio": "digital zoom ratio (telemetry)",
        "gimbal_pitch": "gimbal pitch, degrees, DJI signs (-90 = nadir)",
        "gimbal_roll": "gimbal roll, degrees",
        "gimbal_yaw": "gimbal yaw, degrees",
        "drone_pitch": "aircraft pitch, degrees",
        "drone_roll": "aircraft roll, degrees",
        "drone_yaw": "aircraft yaw, degrees",
        "cam2world": "camera-to-world 4x4 (16 values, row-major), OpenCV camera, "
                     "reconstruction units",
        "K": "intrinsics 3x3 (9 values, row-major) at the model's resolution",
        "model_width": "width the reconstruction ran at, pixels",
        "model_height": "height the reconstruction ran at, pixels",
        "depth_artifact": "content address of the frame's depth map",
        "recon_run_id": "the reconstruction run",
    },
    "detections": {
        "det_id": "detection index within the frame",
        "class": "detected class (species)",
        "score": "segmentation score (SAM 2's predicted IoU)",
        "x1": "mask box left, pixels",
        "y1": "mask box top, pixels",
        "x2": "mask box right, pixels (exclusive)",
        "y2": "mask box bottom, pixels (exclusive)",
        "rle": "the mask, COCO RLE counts at the video's resolution",
        "n_raw": "points under the mask before filtering",
        "n_points": "points kept after the outlier filter",
        "centroid_x": "3D centroid x, reconstruction units",
        "centroid_y": "3D centroid y, reconstruction units",
        "centroid_z": "3D centroid z, reconstruction units",
        "dropped": "why the detection was not tracked (NULL if it was)",
        "track_id": "the track it was assigned to (NULL if none)",
        "reidentified": "assigned by re-identification of a dormant track",
        "seg_run_id": "the segmentation run",
        "track_run_id": "the tracking run",
    },
    "tracklets": {
        "class": "the track's class (species)",
        "first_frame": "first sampled frame of the track",
        "last_frame": "last sampled frame of the track",
        "n_frames": "frames with a detection of the track",
        "n_reidentified": "times the track was re-identified",
        "track_run_id": "the tracking run",
    },
    "rt_runs": {
        "stage": "reconstruction, segmentation or tracking",
        "backend": "the backend that ran",
        "settings": "the run's settings (JSON)",
        "n_frames": "frames the run covered",
    },
    "boxes": {
        "cx": "box centre x, reconstruction units (world)",
        "cy": "box centre y, reconstruction units (world)",
        "cz": "box centre z, reconstruction units (world)",
        "l": "extent along the box's local x",
        "w": "extent along the box's local y",
        "h": "extent along the box's local z",
        "qw": "rotation box-local to world, quaternion w",
        "qx": "rotation quaternion x",
        "qy": "rotation quaternion y",
        "qz": "rotation quaternion z",
        "source": "auto, edited, interpolated, copied, snapped, ...",
        "keyframe": "none, full or semantic",
        "reviewed": "accepted, rejected or NULL",
        "last_position": "log position of the last event that changed the box",
        "det_track_id": "the tracker's track whose detection the box was fitted to (differs "
                        "from track_id after a merge or split; NULL without a detection)",
    },
    "track_lineage": {
        "origin_track_id": "the tracker's track this track descends from (itself unless "
                           "split from another)",
        "parent_track_id": "the track it was split from (NULL if none)",
        "split_frame": "the frame the split starts at (NULL if none)",
    },
    "face_labels": {
        **{f: f"the box axis (+x, -x, +y, -y, +z, -z) that is the {f} face"
           for f in ("front", "back", "left", "right", "top", "bottom")},
        "source": "auto, or where a person's labels came from",
    },
    "history": {
        "event_type": "the event that touched the box",
        "before": "the box before (JSON)",
        "after": "the box after (JSON)",
    },
    "face_visibility": {
        "face": _FACE,
        "visible": "n . v_hat above the visibility threshold",
        "cos_view": "n . v_hat, the face normal against the direction to the camera",
        "v": "viewing-angle term V = |n . v_hat|",
        "a": "projected-area term A (1 at the reference share of the image)",
        "d": "centrality term D (1 at the image centre)",
        "r": "foreshortening term R (projected aspect against the true one)",
        "q": "quality Q = (V + A + D + R) / 4, 0 when not visible",
        "occlusion_pct": "percent of the face hidden by other animals' boxes",
        "e": "effective visibility E = V (1 - occlusion / 100)",
        "grade": _GRADE + " from Q and occlusion",
        "occluder_track_id": "the track hiding most of the face",
    },
    "coverage": {
        **{f"c_{f}": f"share of the track's frames with the {f} face covered"
           for f in ("front", "back", "left", "right", "top")},
        "diversity": "normalised Shannon diversity of the coverage vector",
        "n_covered": "faces with a frame of good quality",
        "grade": _GRADE + " by covered faces",
        "covered": "faces covered",
        "never_seen": "faces never seen at useful quality",
        "consistently_occluded": "faces occluded whenever seen",
        "mean_e": "mean effective visibility of the visible faces",
        "hard_to_photograph": "mean E under 0.5",
        "primary_occluder": "the track that hides this one most",
        "n_frames": "frames of the track scored",
        "stale": "the video's boxes changed after the run (rerun `wildlift viewpoints`)",
    },
    "face_summary": {
        "face": _FACE,
        "coverage": "share of frames with the face covered",
        "max_q": "best quality of the face",
        "mean_e": "mean effective visibility",
        "best_frame": "frame of the best quality",
        "worst_frame": "frame of the worst quality",
        "covered": "the face counts as covered",
        "never_seen": "never seen at useful quality",
        "consistently_occluded": "occluded whenever seen",
    },
    "exemplars": {
        "face": _FACE,
        "rank": "rank among the face's exemplars (temporal NMS), 1 best",
        "q": "quality Q at the frame",
        "e": "effective visibility E at the frame",
    },
    "frame_viewpoints": {
        "azimuth_deg": "camera azimuth on the animal, degrees (0 = front)",
        "elevation_deg": "camera elevation on the animal, degrees",
        "wildbook": "the Wildbook viewpoint label",
        "dominant_face": "the face seen best",
        "occlusion_pct": "percent of the visible faces hidden by other animals (3D)",
        "mask_overlap_pct": "percent of the mask box overlapped by other masks (2D)",
        "discrepancy_pct": "3D occlusion minus 2D overlap",
    },
    "viewpoint_suggestions": {
        "face": "the face not covered",
        "reason": "never_seen or not_covered",
        "frame": "the track's middle frame, whose box and camera the suggestion uses",
        "azimuth_deg": "where the camera should be: azimuth in the animal's body frame, "
                       "degrees (NULL for the top)",
        "elevation_deg": "elevation in the animal's body frame, degrees",
        "dx": "unit direction from the animal to the camera (world), x",
        "dy": "world direction, y",
        "dz": "world direction, z",
        "bearing_deg": "compass bearing of that direction, degrees clockwise from north "
                       "(NULL without gimbal telemetry)",
        "elevation_world_deg": "elevation above the horizon, degrees (NULL without "
                               "telemetry)",
    },
    "viewpoint_runs": {
        "settings": "the run's settings (JSON)",
        "as_of_position": "log position the run read the boxes at",
        "n_tracks": "tracks scored",
        "n_frames": "frames scored",
        "boxes_changed_at": "log position of the first change of the boxes after the run "
                            "(NULL while the run is current)",
    },
    "notes": {
        "event_id": "the note's event id",
        "text": "the note",
    },
    "frame_scale": {
        "metres_per_unit": "this frame's metres per reconstruction unit (telemetry altitude "
                           "over the camera's height above the ground), from the latest fit",
    },
    "imported_tracks": {
        "import_id": "the import (TracksImported) the row came from",
        "det_id": "our detection one of their boxes matched",
        "cvat_track_id": "their track (the CVAT file's track id)",
        "label": "their track's label",
        "iou": "IoU of their box and our detection's mask box",
    },
    "track_imports": {
        "import_id": "the import (TracksImported)",
        "file": "the imported file's name",
        "sha256": "the imported file's sha256",
        "convention": "how outside boxes were read: cvat or kabr",
        "min_iou": "the least IoU of a match",
        "seg_run_id": "the segmentation run whose detections were matched",
        "cvat_track_id": "their track (the CVAT file's track id)",
        "label": "their track's label",
        "n_boxes": "their boxes on our sampled frames",
        "n_unmatched": "of those, the boxes that matched no detection of ours",
    },
}


def describe(table: str, column: str) -> str:
    """A column's description ("" if none is written)."""
    return DESCRIPTIONS.get(table, {}).get(column) or DESCRIPTIONS["*"].get(column, "")


def export_catalog(store_path: Path, out_dir: Path, *, videos: Sequence[str] = (),
                   where: str | None = None, only_reviewed: bool = False) -> ExportResult:
    """Write the catalog of ``store_path``'s views (every video's rows, or those of
    ``videos``) to ``out_dir`` (new or empty); with ``where`` or ``only_reviewed``, only the
    rows `SELECTION_RULES` keep for the boxes they select. ``n_boxes`` counts the exported
    ``boxes`` rows. A bad predicate is refused before anything is written."""
    filtered = where is not None or only_reviewed
    condition = selection_sql(where, only_reviewed) if filtered else None
    with as_session(store_path).reading() as opened:
        known = known_videos(opened, videos)
        # Which videos each table has rows of; a bad predicate fails here, before anything
        # is written.
        parts = {name: _videos_of(opened, name, videos, condition) for name in EXPORTED_TABLES}
        out = prepare_out_dir(out_dir)
        # A video's rows of one table at a time: memory holds a few partitions, not the
        # store. Files are written on a thread of their own while DuckDB reads the next
        # (both release the GIL).
        with _Writer() as writer:
            entries = {name: _write_table(out, name, opened, videos, condition, parts[name],
                                          writer) for name in EXPORTED_TABLES}
        position = opened.head_position()
    selection = {
        "filtered": filtered, "where": where, "only_reviewed": only_reviewed,
        "videos": sorted(videos) if videos else known,
        "rules": ({name: RULES[SELECTION_RULES[name]][0] for name in EXPORTED_TABLES}
                  if filtered else {}),
    }
    _write_database(out, entries, selection, position)
    manifest = {"format": FORMAT, "version": VERSION, "store_position": position,
                "usage": USAGE, "selection": selection, "tables": entries}
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    if filtered:
        n_videos = len(parts["boxes"] or [])
    else:
        n_videos = len(videos) if videos else len(known)
    return ExportResult.of(out, entries["boxes"]["rows"], n_videos)


def _selected_cte(condition: str, videos: Sequence[str]) -> str:
    """``WITH selected AS (...)``: the selected boxes' keys, for the `RULES`."""
    in_videos = ""
    if videos:
        in_videos = " AND b.video_id IN (" + ", ".join(
            "'" + v.replace("'", "''") + "'" for v in videos) + ")"
    return ("WITH selected AS (SELECT DISTINCT b.video_id, b.track_id, b.frame, "
            f"b.det_track_id FROM boxes b WHERE {condition}{in_videos}) ")


def open_catalog(path: Path) -> duckdb.DuckDBPyConnection:
    """A read-only connection to a catalog (its folder or its ``catalog.duckdb``) whose
    views work from any working directory (``file_search_path`` is set to the folder)."""
    path = Path(path)
    folder = path if path.is_dir() else path.parent
    database = folder / DATABASE
    if not database.is_file():
        raise InputError(f"{folder}: not a catalog (no {DATABASE})")
    return duckdb.connect(str(database), read_only=True,
                          config={"file_search_path": str(folder.resolve())})


def _quote(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _videos_of(opened: Any, name: str, videos: Sequence[str], condition: str | None
               ) -> list[str] | None:
    """The videos with rows of view ``name`` to export, in order; None for a view that is
    not partitioned by video (a bad predicate fails here, on the first view)."""
    if not _partitioned(opened, name):
        if condition is not None:
            _rows(opened, name, videos, condition, None, "count(*)")
        return None
    rows = _rows(opened, name, videos, condition, None, f"DISTINCT t.{PARTITION}",
                 order=f"t.{PARTITION}")
    return [r[PARTITION] for r in rows.to_pylist()]


def _partitioned(opened: Any, name: str) -> bool:
    return PARTITION in opened.query(f"SELECT * FROM {_quote(name)} LIMIT 0").column_names


def _rows(opened: Any, name: str, videos: Sequence[str], condition: str | None,
          video: str | None, columns: str = "*", order: str | None = None) -> pa.Table:
    """``columns`` of view ``name`` over the rows to export: ``videos``' rows (of ``video``
    alone if given), and with ``condition`` those its `SELECTION_RULES` keep."""
    conditions, params = [], []
    if video is not None:
        conditions.append(f"t.{PARTITION} = ?")
        params.append(video)
    elif videos and _partitioned(opened, name):
        conditions.append(f"t.{PARTITION} IN ({', '.join('?' * len(videos))})")
        params.extend(videos)
    selected = ""
    if condition is not None:
        if name not in SELECTION_RULES:
            raise ExportError(f"catalog: no selection rule for the view {name!r}")
        conditions.append(f"({RULES[SELECTION_RULES[name]][1]})")
        selected = _selected_cte(condition, [video] if video is not None else videos)
    where = f" WHERE {' AND '.join(conditions)}" if conditions else ""
    tail = f" ORDER BY {order}" if order else ""
    return opened.query(f"{selected}SELECT {columns} FROM {_quote(name)} t{where}{tail}",
                        params or None)


def _order(opened: Any, name: str) -> str:
    """The catalog's order of view ``name``'s rows (an ORDER BY list)."""
    columns = opened.query(f"SELECT * FROM {_quote(name)} LIMIT 0").column_names
    key = [c for c in SORT_KEY if c in columns] + [c for c in columns if c not in SORT_KEY]
    return ", ".join(f"t.{_quote(c)} ASC NULLS LAST" for c in key)


def _normalised(table: pa.Table) -> pa.Table:
    """Timestamps in UTC whatever the session's time zone, so bytes never depend on it."""
    fields = []
    for field in table.schema:
        if pa.types.is_timestamp(field.type) and field.type.tz is not None:
            field = field.with_type(pa.timestamp(field.type.unit, tz="UTC"))
        fields.append(field)
    return table.cast(pa.schema(fields))


def _write_parquet(table: pa.Table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="zstd", compression_level=3,
                   row_group_size=1 << 20)


class _Writer:
    """Writes Parquet files on one background thread, two at most waiting; the block
    ends when every file is written (and raises the first failure)."""

    def __init__(self) -> None:
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="catalog")
        self._pending: collections.deque[concurrent.futures.Future[None]] = collections.deque()

    def write(self, table: pa.Table, path: Path) -> None:
        self._pending.append(self._pool.submit(_write_parquet, table, path))
        while len(self._pending) > 2:
            self._pending.popleft().result()

    def __enter__(self) -> _Writer:
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            while self._pending:
                self._pending.popleft().result()
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)


def _write_table(out: Path, name: str, opened: Any, videos: Sequence[str],
                 condition: str | None, parts: list[str] | None, writer: _Writer
                 ) -> dict[str, Any]:
    """Write view ``name``: a file per video of ``parts`` (None: one file for the view)."""
    files, rows = [], 0
    schema = None
    order = _order(opened, name)  # once per view, not once per video
    for video in parts or []:
        part = _normalised(_rows(opened, name, videos, condition, video, order=order))
        schema = part.schema
        rel = f"{name}/{PARTITION}={video}/{PART}"
        writer.write(part.drop_columns([PARTITION]), inside(out, rel))
        files.append(rel)
        rows += part.num_rows
    if parts:
        glob = f"{name}/*/*.parquet"
    else:
        table = _normalised(_rows(opened, name, videos, condition, None, order=order))
        schema, rows = table.schema, table.num_rows
        glob = f"{name}/{PART}"
        writer.write(table, out / glob)
        files.append(glob)
    assert schema is not None
    return {"path": glob, "files": files, "rows": rows,
            "partitioned_by": [PARTITION] if parts else [],
            "columns": [{"name": f.name, "type": "", "description": describe(name, f.name)}
                        for f in schema]}


def _scan(entry: dict[str, Any]) -> str:
    path = entry["path"].replace("'", "''")
    if entry["partitioned_by"]:
        types = ", ".join(f"'{c}': VARCHAR" for c in entry["partitioned_by"])
        return (f"read_parquet('{path}', hive_partitioning = true, hive_types = {{{types}}}, "
                "hive_types_autocast = false)")
    return f"read_parquet('{path}')"


def _write_database(out: Path, entries: dict[str, dict[str, Any]], selection: dict[str, Any],
                    position: int) -> None:
    """``catalog.duckdb``: a view per table over its Parquet, columns in the view's order,
    with the descriptions as comments, and the `SELECTION_VIEW`; fills each column's
    DuckDB type in ``entries``."""
    con = duckdb.connect(config={"file_search_path": str(out.resolve())})
    try:
        database = str(out / DATABASE).replace("'", "''")
        con.execute(f"ATTACH '{database}' AS catalog (STORAGE_VERSION '{STORAGE_VERSION}')")
        for name, entry in entries.items():
            columns = ", ".join(_quote(c["name"]) for c in entry["columns"])
            con.execute(f"CREATE VIEW catalog.{_quote(name)} AS SELECT {columns} "
                        f"FROM {_scan(entry)}")
            types = {r[0]: r[1] for r in
                     con.sql(f"DESCRIBE catalog.{_quote(name)}").fetchall()}
            for column in entry["columns"]:
                column["type"] = types[column["name"]]
                if column["description"]:
                    text = column["description"].replace("'", "''")
                    con.execute(f"COMMENT ON COLUMN catalog.{_quote(name)}."
                                f"{_quote(column['name'])} IS '{text}'")
        # Values, not parameters: a view's text is stored, its parameters are not.
        predicate = ("NULL" if selection["where"] is None
                     else "'" + selection["where"].replace("'", "''") + "'")
        listed = ", ".join("'" + v.replace("'", "''") + "'" for v in selection["videos"])
        con.execute(f"CREATE VIEW catalog.{SELECTION_VIEW} AS SELECT "
                    f"{str(selection['filtered']).upper()} AS filtered, "
                    f"CAST({predicate} AS VARCHAR) AS \"where\", "
                    f"{str(selection['only_reviewed']).upper()} AS only_reviewed, "
                    f"CAST([{listed}] AS VARCHAR[]) AS videos, "
                    f"CAST({int(position)} AS BIGINT) AS store_position")
        con.execute("DETACH catalog")
    finally:
        con.close()
