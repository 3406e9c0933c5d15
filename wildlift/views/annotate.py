"""The A views: ``boxes``, ``face_labels`` and ``history``.

Inputs are kept in their own tables (``box_fits``, ``box_edits``, ``keyframes``,
``face_keys``, ``reviews``); the effective rows follow `wildlift.annotate.effective`.
An event only recomputes the frames it can change: an edit its own frame, a keyframe the
span to its neighbouring keyframes, a face label the span to its neighbouring labelled
frames. So one edit on a 10,000-frame track touches one row, not the track.

Merges and splits move a track's inputs to another track id; each fit keeps the id of the
tracker's track it was fitted to (``det_track_id``, on ``boxes`` too), which is how a box
finds its detection afterwards, and ``track_lineage`` records where every track id came
from (a split's new track descends from its parent's tracker track, whose class it has).
A refit of the same tracking run puts each new fit where that tracker track's fit is now
(`route_fits`), so merges and splits survive it; fits of another tracking run are of other
identities and go to their own track ids.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import duckdb
import numpy as np
import orjson
import pyarrow as pa

from store import registered
from wildlift.annotate.effective import (
    EffectiveBox,
    TrackState,
    affected_frames,
    affected_label_frames,
    effective_boxes,
    effective_labels,
    plan_merge,
    route_fits,
)
from wildlift.annotate.faces import complete_labels
from wildlift.views.base import VideoProjector

_LIST = pa.list_(pa.float64())
_FEW_ROWS = 16
_FACE_COLUMNS = ("front", "back", "left", "right", "top", "bottom")
# LEFT and RIGHT are SQL keywords: face columns are always quoted.
_FACES_SQL = ", ".join(f'"{c}"' for c in _FACE_COLUMNS)


class AnnotateProjector(VideoProjector):
    name = "annotate"
    version = 9
    tables = ("box_fits", "box_edits", "keyframes", "face_keys", "reviews", "boxes",
              "face_labels", "history", "track_lineage", "video_scale", "frame_scale",
              "track_dims")
    event_types = ("BoxesFitted", "FittingRan", "BoxSet", "KeyframeSet", "FacesLabelled",
                   "BoxReviewed", "TracksMerged", "TrackSplit", "TrackDimsSet")

    def create(self, con: duckdb.DuckDBPyConnection) -> None:
        key = "video_id VARCHAR NOT NULL, track_id BIGINT NOT NULL, frame BIGINT NOT NULL"
        faces = ", ".join(f'"{c}" VARCHAR' for c in _FACE_COLUMNS)
        con.execute(f"CREATE TABLE box_fits ({key}, center DOUBLE[], dims DOUBLE[], "
                    "quat DOUBLE[], heading_confidence DOUBLE, n_points BIGINT, "
                    "fit_run_id VARCHAR, det_track_id BIGINT, track_run_id VARCHAR, "
                    "confidence DOUBLE, silhouette DOUBLE)")
        con.execute(f"CREATE TABLE box_edits ({key}, center DOUBLE[], dims DOUBLE[], "
                    "quat DOUBLE[], source VARCHAR, global_position BIGINT)")
        con.execute(f"CREATE TABLE keyframes ({key}, mode VARCHAR)")
        con.execute(f"CREATE TABLE face_keys ({key}, {faces})")
        con.execute(f"CREATE TABLE reviews ({key}, verdict VARCHAR)")
        con.execute(f"""CREATE TABLE boxes ({key}, cx DOUBLE, cy DOUBLE, cz DOUBLE,
            l DOUBLE, w DOUBLE, h DOUBLE, qw DOUBLE, qx DOUBLE, qy DOUBLE, qz DOUBLE,
            source VARCHAR, keyframe VARCHAR, reviewed VARCHAR, last_position BIGINT,
            det_track_id BIGINT, confidence DOUBLE, silhouette DOUBLE)""")
        con.execute(f"CREATE TABLE face_labels ({key}, {faces}, source VARCHAR)")
        # Every id a track of the video ever had (so a split never hands out an old one),
        # the tracker's track it descends from, and the split that made it.
        con.execute("""CREATE TABLE track_lineage (video_id VARCHAR NOT NULL,
            track_id BIGINT NOT NULL, origin_track_id BIGINT NOT NULL, parent_track_id BIGINT,
            split_frame BIGINT, PRIMARY KEY (video_id, track_id))""")
        # The latest fitting run's metres per reconstruction unit (docs/fitting.md §7).
        con.execute("""CREATE TABLE video_scale (video_id VARCHAR PRIMARY KEY,
            fit_run_id VARCHAR, metres_per_unit DOUBLE, spread DOUBLE, n_frames BIGINT)""")
        con.execute("""CREATE TABLE frame_scale (video_id VARCHAR NOT NULL,
            frame BIGINT NOT NULL, metres_per_unit DOUBLE, PRIMARY KEY (video_id, frame))""")
        # The size a person set for a whole track (`TrackDimsSet`).
        con.execute("""CREATE TABLE track_dims (video_id VARCHAR NOT NULL,
            track_id BIGINT NOT NULL, dims DOUBLE[], global_position BIGINT,
            PRIMARY KEY (video_id, track_id))""")
        con.execute("""CREATE TABLE history (video_id VARCHAR NOT NULL, track_id BIGINT,
            frame BIGINT, global_position BIGINT, actor VARCHAR, event_type VARCHAR,
            before VARCHAR, after VARCHAR, recorded_at TIMESTAMPTZ)""")

    def tables_changed(self, event_types: set[str]) -> tuple[str, ...]:
        if not event_types <= set(_WRITES):
            return self.tables  # merges, splits: any of them
        return tuple(sorted({t for e in event_types for t in _WRITES[e]}))

    def apply(self, con: duckdb.DuckDBPyConnection, events: pa.Table) -> None:
        columns = {name: events.column(name).to_pylist()
                   for name in ("event_type", "global_position", "actor", "recorded_at",
                                "payload")}
        run: list[tuple[dict[str, Any], tuple]] = []
        for i, event_type in enumerate(columns["event_type"]):
            payload = orjson.loads(columns["payload"][i])
            meta = (columns["global_position"][i], columns["actor"][i],
                    columns["recorded_at"][i])
            if event_type == "BoxSet":
                run.append((payload, meta))
                continue
            if run:
                _box_sets(con, run)
                run = []
            _HANDLERS[event_type](con, payload, meta)
        if run:
            _box_sets(con, run)


# --- reading a track's state -------------------------------------------------------------


Rows = Callable[[str, list[Any]], list[tuple]]
"""Runs one SELECT with parameters and returns its rows."""
Table = Callable[[str, list[Any]], pa.Table]
"""Runs one SELECT with parameters and returns it as Arrow."""


def track_state(rows: Rows, table: Table, video: str, track: int,
                fit_frames: tuple[int, int] | None = None) -> TrackState:
    """The track's inputs; fits only within ``fit_frames`` (inclusive; None: all), plus
    those at its keyframes and labelled frames, which interpolation and label transfer
    read. Works on the projector's connection and on an opened store alike (`store_reads`)."""
    state = _inputs(rows, video, [track])[track]
    args = [video, track]
    for frame, c, d, q, source in rows("SELECT frame, center, dims, quat, source FROM "
                                       "box_edits WHERE video_id = ? AND track_id = ?", args):
        state.edits[frame] = ((np.array(c), np.array(d), np.array(q)), source)
    anchors = sorted(set(state.keyframes) | set(state.labels))
    if fit_frames is None:
        where, params = "TRUE", args
    else:
        where = "(frame IN (SELECT unnest(?::BIGINT[])) OR frame BETWEEN ? AND ?)"
        params = [*args, anchors, *fit_frames]
    fits = table(f"SELECT frame, center, dims, quat, det_track_id, confidence, silhouette "
                 f"FROM box_fits "
                 f"WHERE video_id = ? AND track_id = ? AND {where}", params)
    # Whole columns at once: a keyframe span holds about a thousand fits.
    frames = fits.column("frame").to_pylist()
    arrays = [np.asarray(fits.column(name).combine_chunks().flatten()).reshape(len(frames), n)
              for name, n in (("center", 3), ("dims", 3), ("quat", 4))]
    for i, frame in enumerate(frames):
        state.fits[frame] = (arrays[0][i], arrays[1][i], arrays[2][i])
    state.detected.update(zip(frames, fits.column("det_track_id").to_pylist(), strict=True))
    state.confidence.update(zip(frames, fits.column("confidence").to_pylist(), strict=True))
    state.silhouette.update(zip(frames, fits.column("silhouette").to_pylist(), strict=True))
    return state


def _inputs(rows: Rows, video: str, tracks: Sequence[int]) -> dict[int, TrackState]:
    """A state per track holding its keyframes, labelled frames and set size (the inputs
    that decide which fits the rest of its state needs)."""
    states = {t: TrackState() for t in tracks}
    # One statement for the three tables (statements, not rows, are what an edit pays for):
    # a keyframe's mode, or a labelled frame's faces, as a list; a size as dims.
    for kind, t, f, names, dims in rows(_INPUTS_SQL, [video, list(tracks)]):
        if kind == 0:
            states[t].keyframes[f] = names[0]
        elif kind == 1:
            states[t].labels[f] = dict(zip(_FACE_COLUMNS, names, strict=True))
        else:
            states[t].dims = np.array(dims, dtype=float)
    return states


_INPUTS_SQL = " UNION ALL ".join(
    f"SELECT {kind} AS kind, track_id, {frame}, {names}, {dims} FROM {table} "
    "WHERE video_id = $1 AND list_contains($2, track_id)"
    for kind, table, frame, names, dims in (
        (0, "keyframes", "frame", "[mode]", "NULL::DOUBLE[]"),
        (1, "face_keys", "frame", f"[{_FACES_SQL}]", "NULL::DOUBLE[]"),
        (2, "track_dims", "NULL::BIGINT", "NULL::VARCHAR[]", "dims")))


def store_reads(opened: Any) -> tuple[Rows, Table]:
    """`track_state`'s readers on an opened store (or its snapshot)."""
    def rows(sql: str, params: list[Any]) -> list[tuple]:
        table = opened.query(sql, params)
        return list(zip(*(c.to_pylist() for c in table.columns), strict=True))

    return rows, opened.query


def track_classes(opened: Any, video_id: str) -> dict[int, str]:
    """``{track_id: class}`` of the video's tracks as people left them: a split's new
    track has the class of the tracker's track it descends from (``track_lineage``); a
    tracker track not yet fitted has its own."""
    # A tracker track gets its lineage row with its first fit: before that (the first fit
    # of a video reads this) its class is its own tracklet's.
    return {r["track_id"]: r["class"] for r in opened.query(
        "SELECT l.track_id, t.class FROM track_lineage l JOIN tracklets t ON "
        "t.video_id = l.video_id AND t.track_id = l.origin_track_id WHERE l.video_id = ? AND "
        "t.class IS NOT NULL UNION ALL SELECT t.track_id, t.class FROM tracklets t WHERE "
        "t.video_id = ? AND t.class IS NOT NULL AND NOT EXISTS (SELECT 1 FROM track_lineage "
        "l WHERE l.video_id = t.video_id AND l.track_id = t.track_id)",
        [video_id, video_id]).to_pylist()}


def box_frames(rows: Rows, video: str, track: int) -> dict[int, bool]:
    """``{frame: rejected}`` of the track's boxes (what `plan_merge` reads)."""
    return {f: verdict == "rejected" for f, verdict in rows(
        "SELECT frame, reviewed FROM boxes WHERE video_id = ? AND track_id = ?",
        [video, track])}


def _rows(con: duckdb.DuckDBPyConnection) -> Rows:
    return lambda sql, params: con.execute(sql, params).fetchall()


def _state(con: duckdb.DuckDBPyConnection, video: str, track: int,
           fit_frames: tuple[int, int] | None) -> TrackState:
    return track_state(_rows(con),
                       lambda sql, params: con.sql(sql, params=params).to_arrow_table(),
                       video, track, fit_frames)


def _rewrite(con: duckdb.DuckDBPyConnection, video: str, track: int, state: TrackState,
             boxes_range: tuple[int, int] | None, labels_range: tuple[int, int] | None,
             position: int) -> None:
    """Recompute the effective boxes and labels of the track in the given frame ranges
    (None: the whole track)."""
    if boxes_range is None or labels_range is None:
        frames = None
    else:
        lo = min(boxes_range[0], labels_range[0])
        hi = max(boxes_range[1], labels_range[1])
        frames = range(lo, hi + 1)
    boxes = effective_boxes(state, frames)
    in_boxes = [b for b in boxes if boxes_range is None
                or boxes_range[0] <= b.frame <= boxes_range[1]]
    _replace(con, "boxes", video, track, boxes_range,
             _box_rows(con, video, track, in_boxes, state, position))
    labels = effective_labels(state, [b for b in boxes if labels_range is None
                                      or labels_range[0] <= b.frame <= labels_range[1]])
    _replace(con, "face_labels", video, track, labels_range, pa.table({
        "video_id": [video] * len(labels), "track_id": [track] * len(labels),
        "frame": [f for f, _, _ in labels],
        **{c: [lab[c] for _, lab, _ in labels] for c in _FACE_COLUMNS},
        "source": [s for _, _, s in labels]}))


def _box_rows(con: duckdb.DuckDBPyConnection, video: str, track: int,
              boxes: list[EffectiveBox], state: TrackState, position: int) -> pa.Table:
    reviews = dict(con.execute("SELECT frame, verdict FROM reviews WHERE video_id = ? AND "
                               "track_id = ?", [video, track]).fetchall())
    detected, confidence = state.detected, state.confidence
    c = np.array([b.center for b in boxes]).reshape(-1, 3)
    d = np.array([b.dims for b in boxes]).reshape(-1, 3)
    q = np.array([b.quat_wxyz for b in boxes]).reshape(-1, 4)
    n = len(boxes)
    return pa.table({
        "video_id": [video] * n, "track_id": [track] * n, "frame": [b.frame for b in boxes],
        "cx": c[:, 0], "cy": c[:, 1], "cz": c[:, 2], "l": d[:, 0], "w": d[:, 1], "h": d[:, 2],
        "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
        "source": [b.source for b in boxes], "keyframe": [b.keyframe for b in boxes],
        "reviewed": pa.array([reviews.get(b.frame) for b in boxes], pa.string()),
        "last_position": [position] * n,
        "det_track_id": pa.array([detected.get(b.frame) for b in boxes], pa.int64()),
        # Only a box shown as fitted carries the fit's confidence and agreement.
        "confidence": pa.array([confidence.get(b.frame) if b.source == "auto" else None
                                for b in boxes], pa.float64()),
        "silhouette": pa.array([state.silhouette.get(b.frame) if b.source == "auto" else None
                                for b in boxes], pa.float64())})


def _replace(con: duckdb.DuckDBPyConnection, table: str, video: str, track: int,
             frames: tuple[int, int] | None, rows: pa.Table) -> None:
    if frames is None:
        con.execute(f"DELETE FROM {table} WHERE video_id = ? AND track_id = ?", [video, track])
    else:
        con.execute(f"DELETE FROM {table} WHERE video_id = ? AND track_id = ? AND frame "
                    "BETWEEN ? AND ?", [video, track, *frames])
    names = ", ".join(f'"{c}"' for c in rows.column_names)
    if 0 < rows.num_rows <= _FEW_ROWS:
        # A few rows bind as parameters faster than a registered Arrow table scans.
        marks = "(" + ", ".join("?" * rows.num_columns) + ")"
        con.execute(f"INSERT INTO {table} ({names}) VALUES "
                    + ", ".join([marks] * rows.num_rows),
                    [v for row in zip(*(c.to_pylist() for c in rows.columns), strict=True)
                     for v in row])
    elif rows.num_rows:
        with registered(con, "_annotate_batch", rows):
            con.execute(f"INSERT INTO {table} ({names}) SELECT {names} FROM _annotate_batch")


def _history(con: duckdb.DuckDBPyConnection, p: dict[str, Any], meta: tuple, event_type: str,
             before: Any, after: Any) -> None:
    position, actor, recorded_at = meta
    con.execute("INSERT INTO history VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", [
        p["video_id"], p.get("track_id"), p.get("frame"), position, actor, event_type,
        None if before is None else orjson.dumps(before).decode(),
        None if after is None else orjson.dumps(after).decode(), recorded_at])


def _box_json(con: duckdb.DuckDBPyConnection, video: str, track: int, frame: int
              ) -> dict[str, Any] | None:
    row = con.execute("SELECT cx, cy, cz, l, w, h, qw, qx, qy, qz, source FROM boxes WHERE "
                      "video_id = ? AND track_id = ? AND frame = ?",
                      [video, track, frame]).fetchall()
    if not row:
        return None
    r = row[0]
    return {"center": list(r[0:3]), "dims": list(r[3:6]), "quat": list(r[6:10]),
            "source": r[10]}


def _track_bounds(con: duckdb.DuckDBPyConnection, video: str, track: int) -> tuple[int, int]:
    row = con.execute("SELECT min(frame), max(frame) FROM box_fits WHERE video_id = ? AND "
                      "track_id = ?", [video, track]).fetchall()[0]
    return (row[0] or 0, row[1] or 0)


# --- handlers ----------------------------------------------------------------------------


def _fitted(con: duckdb.DuckDBPyConnection, p: dict[str, Any], meta: tuple) -> None:
    video, tracker = p["video_id"], p["track_id"]
    # A refit of the same tracking run puts each fit on the track that holds the tracker
    # track's fit there now: the merges and splits people made stay made.
    owners = dict(con.execute(
        "SELECT frame, track_id FROM box_fits WHERE video_id = ? AND det_track_id = ? AND "
        "track_run_id = ?", [video, tracker, p["track_run_id"]]).fetchall())
    before = {t for (t,) in con.execute("SELECT DISTINCT track_id FROM box_fits WHERE "
                                        "video_id = ? AND det_track_id = ?",
                                        [video, tracker]).fetchall()}
    con.execute("DELETE FROM box_fits WHERE video_id = ? AND det_track_id = ?",
                [video, tracker])
    boxes = p["boxes"]
    n = len(boxes)
    frames = [b["frame"] for b in boxes]
    tracks = route_fits(frames, owners, tracker)
    rows = pa.table({
        "video_id": [video] * n, "track_id": pa.array(tracks, pa.int64()), "frame": frames,
        "center": pa.array([b["center"] for b in boxes], _LIST),
        "dims": pa.array([b["dims"] for b in boxes], _LIST),
        "quat": pa.array([b["quat"] for b in boxes], _LIST),
        "heading_confidence": [float(b["heading_confidence"]) for b in boxes],
        "n_points": [b["n_points"] for b in boxes], "fit_run_id": [p["run_id"]] * n,
        "det_track_id": [tracker] * n, "track_run_id": [p["track_run_id"]] * n,
        "confidence": pa.array([b.get("confidence") for b in boxes], pa.float64()),
        "silhouette": pa.array([b.get("silhouette") for b in boxes], pa.float64())})
    with registered(con, "_annotate_batch", rows):
        con.execute("INSERT INTO box_fits SELECT * FROM _annotate_batch")
    con.execute("INSERT INTO track_lineage VALUES (?, ?, ?, NULL, NULL) ON CONFLICT DO NOTHING",
                [video, tracker, tracker])
    for t in sorted(before | set(tracks) | {tracker}):
        _rewrite(con, video, t, _state(con, video, t, None), None, None, meta[0])


def _fitting_ran(con: duckdb.DuckDBPyConnection, p: dict[str, Any], meta: tuple) -> None:
    # The fits of tracker tracks this run did not fit are gone; a track left without any
    # fit is gone from the views, the others are recomputed without them.
    video = p["video_id"]
    con.execute("DELETE FROM video_scale WHERE video_id = ?", [video])
    con.execute("DELETE FROM frame_scale WHERE video_id = ?", [video])
    if p.get("scale"):
        s = p["scale"]
        con.execute("INSERT INTO video_scale VALUES (?, ?, ?, ?, ?)", [
            video, p["run_id"], s["metres_per_unit"], s["spread"], s["n_frames"]])
        if s.get("per_frame"):
            per_frame = pa.table({
                "video_id": [video] * len(s["per_frame"]),
                "frame": pa.array([f["frame"] for f in s["per_frame"]], pa.int64()),
                "metres_per_unit": [float(f["metres_per_unit"]) for f in s["per_frame"]]})
            with registered(con, "_frame_scale", per_frame):
                con.execute("INSERT INTO frame_scale SELECT * FROM _frame_scale")
    stale = [t for (t,) in con.execute(
        "SELECT DISTINCT track_id FROM box_fits WHERE video_id = ? AND fit_run_id <> ?",
        [video, p["run_id"]]).fetchall()]
    con.execute("DELETE FROM box_fits WHERE video_id = ? AND fit_run_id <> ?",
                [video, p["run_id"]])
    for t in stale:
        if con.execute("SELECT count(*) FROM box_fits WHERE video_id = ? AND track_id = ?",
                       [video, t]).fetchall()[0][0]:
            _rewrite(con, video, t, _state(con, video, t, None), None, None, meta[0])
        else:
            for table in ("boxes", "face_labels"):
                con.execute(f"DELETE FROM {table} WHERE video_id = ? AND track_id = ?",
                            [video, t])


def _box_set(con: duckdb.DuckDBPyConnection, p: dict[str, Any], meta: tuple) -> None:
    video, track, frame = p["video_id"], p["track_id"], p["frame"]
    before_box = _box_json(con, video, track, frame)
    state = _state(con, video, track, (frame, frame))
    before = dataclasses.replace(state, edits=dict(state.edits))
    box = (np.array(p["center"]), np.array(p["dims"]), np.array(p["quat"]))
    state.edits[frame] = (box, p["source"])
    con.execute("DELETE FROM box_edits WHERE video_id = ? AND track_id = ? AND frame = ?",
                [video, track, frame])
    con.execute("INSERT INTO box_edits VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                [video, track, frame, p["center"], p["dims"], p["quat"], p["source"], meta[0]])
    span = affected_frames(before, state, frame)
    # A labelled frame's new rotation changes the labels carried from it to its neighbours.
    if frame in state.labels:
        first, last = _track_bounds(con, video, track)
        near = affected_label_frames(state, frame, first, last)
    else:
        near = span
    labels = (min(span[0], near[0]), max(span[1], near[1]))
    if labels != (frame, frame):
        state = _state(con, video, track, labels)
    _rewrite(con, video, track, state, span, labels, meta[0])
    _history(con, p, meta, "BoxSet", before_box, _box_json(con, video, track, frame))


def _box_sets(con: duckdb.DuckDBPyConnection, run: list[tuple[dict[str, Any], tuple]]) -> None:
    """Consecutive `BoxSet` events (a commit's, often several annotators'): each as
    `_box_set` folds it, with the statements shared. An edit that changes only its own
    frame (not a full keyframe, not a labelled frame) is folded here with one read and one
    write of each table for the whole run; a track with any other edit in the run takes
    `_box_set`, event by event. Tracks do not affect one another, so the order between
    them does not matter; within a track it is kept."""
    video_runs: dict[str, dict[int, list[tuple[dict[str, Any], tuple]]]] = {}
    for p, meta in run:
        video_runs.setdefault(p["video_id"], {}).setdefault(p["track_id"], []).append((p, meta))
    for video, by_track in video_runs.items():
        frames = {t: {p["frame"] for p, _ in events} for t, events in by_track.items()}
        states, shown, reviews = _states_at(con, video, frames)
        simple = {t for t, st in states.items()
                  if not any(st.keyframes.get(f) == "full" or f in st.labels
                             for f in frames[t])}
        for track in sorted(set(by_track) - simple):
            for p, meta in by_track[track]:
                _box_set(con, p, meta)
        if simple:
            _simple_box_sets(con, video, {t: by_track[t] for t in sorted(simple)},
                             {t: states[t] for t in simple}, shown, reviews)


def _simple_box_sets(con: duckdb.DuckDBPyConnection, video: str,
                     by_track: dict[int, list[tuple[dict[str, Any], tuple]]],
                     states: dict[int, TrackState], shown: dict[tuple[int, int], dict[str, Any]],
                     reviews: dict[tuple[int, int], str]) -> None:
    keys = sorted({(t, p["frame"]) for t, events in by_track.items() for p, _ in events})
    in_keys, args = _at_keys(video, keys)
    shown = {key: shown.get(key) for key in keys}
    edits: dict[tuple[int, int], list[Any]] = {}
    boxes: dict[tuple[int, int], EffectiveBox] = {}
    labels: dict[tuple[int, int], tuple[dict[str, str], str]] = {}
    last: dict[tuple[int, int], int] = {}
    history: list[list[Any]] = []
    for track, events in by_track.items():
        state = states[track]
        for p, (position, actor, recorded_at) in events:
            frame = p["frame"]
            key = (track, frame)
            state.edits[frame] = ((np.array(p["center"]), np.array(p["dims"]),
                                   np.array(p["quat"])), p["source"])
            edits[key] = [video, track, frame, p["center"], p["dims"], p["quat"], p["source"],
                          position]
            (box,) = effective_boxes(state, [frame])
            ((_, lab, source),) = effective_labels(state, [box])
            boxes[key], labels[key], last[key] = box, (lab, source), position
            after = {"center": box.center.tolist(), "dims": box.dims.tolist(),
                     "quat": box.quat_wxyz.tolist(), "source": box.source}
            before, shown[key] = shown[key], after
            history.append([video, track, frame, position, actor, "BoxSet",
                            None if before is None else orjson.dumps(before).decode(),
                            orjson.dumps(after).decode(), recorded_at])
    for table in ("box_edits", "boxes", "face_labels"):
        con.execute(f"DELETE FROM {table} WHERE {in_keys}", args)
    _insert_rows(con, "box_edits", None, [edits[k] for k in keys])
    box_rows = []
    for key in keys:
        b, state = boxes[key], states[key[0]]
        auto = b.source == "auto"
        box_rows.append([video, key[0], key[1], *b.center.tolist(), *b.dims.tolist(),
                         *b.quat_wxyz.tolist(), b.source, b.keyframe, reviews.get(key),
                         last[key], state.detected.get(key[1]),
                         state.confidence.get(key[1]) if auto else None,
                         state.silhouette.get(key[1]) if auto else None])
    _insert_rows(con, "boxes", None, box_rows)
    _insert_rows(con, "face_labels", ("video_id", "track_id", "frame", *_FACE_COLUMNS, "source"),
                 [[video, k[0], k[1], *(labels[k][0][c] for c in _FACE_COLUMNS), labels[k][1]]
                  for k in keys])
    _insert_rows(con, "history", None, history)


def _insert_rows(con: duckdb.DuckDBPyConnection, table: str, columns: Sequence[str] | None,
                 rows: list[list[Any]]) -> None:
    """Insert rows given as value lists (in ``columns``' order, else the table's)."""
    if not rows:
        return
    names = "" if columns is None else "(" + ", ".join(f'"{c}"' for c in columns) + ")"
    marks = "(" + ", ".join("?" * len(rows[0])) + ")"
    con.execute(f"INSERT INTO {table} {names} VALUES " + ", ".join([marks] * len(rows)),
                [v for row in rows for v in row])


def _at_keys(video: str, keys: list[tuple[int, int]]) -> tuple[str, list[Any]]:
    """A WHERE clause (and its parameters) for rows of ``video`` at ``(track, frame)``
    keys; one key as plain equalities, which DuckDB runs twice as fast."""
    if len(keys) == 1:
        return "video_id = ? AND track_id = ? AND frame = ?", [video, *keys[0]]
    return ("video_id = ? AND (track_id, frame) IN (SELECT unnest(?::BIGINT[]), "
            "unnest(?::BIGINT[]))", [video, [k[0] for k in keys], [k[1] for k in keys]])


def _states_at(con: duckdb.DuckDBPyConnection, video: str, frames: dict[int, set[int]]
               ) -> tuple[dict[int, TrackState], dict[tuple[int, int], dict[str, Any]],
                          dict[tuple[int, int], str]]:
    """What one-frame edits read: several tracks' inputs at once, with their fits and
    edits only at ``frames`` and at the tracks' keyframes and labelled frames; and the
    boxes shown and the reviews at ``frames`` (``{(track, frame): value}``)."""
    tracks = sorted(frames)
    states = _inputs(_rows(con), video, tracks)
    keys = sorted({(t, f) for t in tracks
                   for f in frames[t] | set(states[t].keyframes) | set(states[t].labels)})
    at, at_args = _at_keys(video, keys)
    edited, edited_args = _at_keys(video, sorted((t, f) for t in tracks for f in frames[t]))
    shown: dict[tuple[int, int], dict[str, Any]] = {}
    reviews: dict[tuple[int, int], str] = {}
    # The four tables in one statement: statements, not rows, are what an edit pays for.
    for kind, t, f, c, d, q, source, detected, confidence, silhouette, verdict in con.execute(
            f"SELECT 0, track_id, frame, center, dims, quat, source, NULL::BIGINT, "
            f"NULL::DOUBLE, NULL::DOUBLE, NULL::VARCHAR FROM box_edits WHERE {at} UNION ALL "
            f"SELECT 1, track_id, frame, center, dims, quat, NULL, det_track_id, confidence, "
            f"silhouette, NULL FROM box_fits WHERE {at} UNION ALL "
            f"SELECT 2, track_id, frame, [cx, cy, cz], [l, w, h], [qw, qx, qy, qz], source, "
            f"NULL, NULL, NULL, NULL FROM boxes WHERE {edited} UNION ALL "
            f"SELECT 3, track_id, frame, NULL, NULL, NULL, NULL, NULL, NULL, NULL, verdict "
            f"FROM reviews WHERE {edited}",
            [*at_args, *at_args, *edited_args, *edited_args]).fetchall():
        if kind == 0:
            states[t].edits[f] = ((np.array(c), np.array(d), np.array(q)), source)
        elif kind == 1:
            state = states[t]
            state.fits[f] = (np.array(c, dtype=float), np.array(d, dtype=float),
                             np.array(q, dtype=float))
            state.detected[f] = detected
            state.confidence[f] = confidence
            state.silhouette[f] = silhouette
        elif kind == 2:
            shown[(t, f)] = {"center": c, "dims": d, "quat": q, "source": source}
        else:
            reviews[(t, f)] = verdict
    return states, shown, reviews


def _track_dims_set(con: duckdb.DuckDBPyConnection, p: dict[str, Any], meta: tuple) -> None:
    video, track = p["video_id"], p["track_id"]
    old = con.execute("SELECT dims FROM track_dims WHERE video_id = ? AND track_id = ?",
                      [video, track]).fetchall()
    con.execute("DELETE FROM track_dims WHERE video_id = ? AND track_id = ?", [video, track])
    if p.get("dims") is not None:
        con.execute("INSERT INTO track_dims VALUES (?, ?, ?, ?)",
                    [video, track, p["dims"], meta[0]])
    _rewrite(con, video, track, _state(con, video, track, None), None, None, meta[0])
    _history(con, p, meta, "TrackDimsSet", {"dims": old[0][0] if old else None},
             {"dims": p.get("dims")})


def _keyframe_set(con: duckdb.DuckDBPyConnection, p: dict[str, Any], meta: tuple) -> None:
    video, track, frame, mode = p["video_id"], p["track_id"], p["frame"], p["mode"]
    before = _state(con, video, track, (frame, frame))
    old = before.keyframes.get(frame, "none")
    con.execute("DELETE FROM keyframes WHERE video_id = ? AND track_id = ? AND frame = ?",
                [video, track, frame])
    if mode != "none":
        con.execute("INSERT INTO keyframes VALUES (?, ?, ?, ?)", [video, track, frame, mode])
    after = _state(con, video, track, (frame, frame))
    span = affected_frames(before, after, frame)
    _rewrite(con, video, track, _state(con, video, track, span), span, span, meta[0])
    _history(con, p, meta, "KeyframeSet", {"mode": old}, {"mode": mode})


def _faces(con: duckdb.DuckDBPyConnection, p: dict[str, Any], meta: tuple) -> None:
    video, track, frame = p["video_id"], p["track_id"], p["frame"]
    labels = complete_labels(p["front"], p["top"], p["left"])
    old = con.execute(f"SELECT {_FACES_SQL} FROM face_labels WHERE video_id = ? "
                      "AND track_id = ? AND frame = ?", [video, track, frame]).fetchall()
    con.execute("DELETE FROM face_keys WHERE video_id = ? AND track_id = ? AND frame = ?",
                [video, track, frame])
    con.execute(f"INSERT INTO face_keys VALUES (?, ?, ?, {', '.join('?' * 6)})",
                [video, track, frame, *(labels[c] for c in _FACE_COLUMNS)])
    first, last = _track_bounds(con, video, track)
    state = _state(con, video, track, (frame, frame))
    span = affected_label_frames(state, frame, first, last)
    _rewrite(con, video, track, _state(con, video, track, span), (frame, frame), span,
             meta[0])
    _history(con, p, meta, "FacesLabelled",
             dict(zip(_FACE_COLUMNS, old[0], strict=True)) if old else None, labels)


def _reviewed(con: duckdb.DuckDBPyConnection, p: dict[str, Any], meta: tuple) -> None:
    video, track, frame = p["video_id"], p["track_id"], p["frame"]
    old = con.execute("SELECT verdict FROM reviews WHERE video_id = ? AND track_id = ? AND "
                      "frame = ?", [video, track, frame]).fetchall()
    con.execute("DELETE FROM reviews WHERE video_id = ? AND track_id = ? AND frame = ?",
                [video, track, frame])
    con.execute("INSERT INTO reviews VALUES (?, ?, ?, ?)", [video, track, frame, p["verdict"]])
    con.execute("UPDATE boxes SET reviewed = ?, last_position = ? WHERE video_id = ? AND "
                "track_id = ? AND frame = ?", [p["verdict"], meta[0], video, track, frame])
    _history(con, p, meta, "BoxReviewed", {"verdict": old[0][0]} if old else None,
             {"verdict": p["verdict"]})


_INPUTS = ("box_fits", "box_edits", "keyframes", "face_keys", "reviews")


def _merged(con: duckdb.DuckDBPyConnection, p: dict[str, Any], meta: tuple) -> None:
    video, kept, gone = p["video_id"], p["track_id"], p["merged_track_id"]
    rows = _rows(con)
    frames = {t: box_frames(rows, video, t) for t in (kept, gone)}
    plan = plan_merge(frames[kept], frames[gone], p["prefer"])
    sized = {t for (t,) in con.execute("SELECT track_id FROM track_dims WHERE video_id = ? AND "
                                       "track_id IN (?, ?)", [video, kept, gone]).fetchall()}
    for table in _INPUTS:
        # The rule of `split_inputs`, in SQL; -1 holds A's rows on their way to B.
        con.execute(f"UPDATE {table} SET track_id = -1 WHERE video_id = ? AND track_id = ? "
                    "AND frame IN (SELECT unnest(?::BIGINT[]))",
                    [video, kept, list(plan.merged_wins)])
        con.execute(f"""UPDATE {table} SET track_id = ? WHERE video_id = ? AND track_id = ?
            AND frame NOT IN (SELECT unnest(?::BIGINT[])) AND frame NOT IN
            (SELECT frame FROM {table} WHERE video_id = ? AND track_id = ?)""",
                    [kept, video, gone, list(plan.kept_wins), video, kept])
        con.execute(f"UPDATE {table} SET track_id = ? WHERE video_id = ? AND track_id = -1",
                    [gone, video])
    # One animal, one size: the kept track's, else the merged one's (`merged_states`).
    con.execute("""INSERT INTO track_dims SELECT video_id, ?, dims, ? FROM track_dims
        WHERE video_id = ? AND track_id = ? ON CONFLICT DO NOTHING""",
                [kept, meta[0], video, gone])
    for t in (kept, gone):
        _rewrite(con, video, t, _state(con, video, t, None), None, None, meta[0])
    # Where both had a box, the other one stays on ``gone``: the history says which frames.
    # The spans and sizes before are what an undo needs (`wildlift.annotate.service`).
    spans = {str(t): [min(f), max(f)] if f else None for t, f in frames.items()}
    _history(con, p, meta, "TracksMerged",
             {"tracks": [kept, gone], "spans": spans,
              "took_size": gone in sized and kept not in sized},
             {"track": kept, "prefer": p["prefer"], "overlap_frames": list(plan.overlap),
              "evidence": p.get("evidence")})


def _split(con: duckdb.DuckDBPyConnection, p: dict[str, Any], meta: tuple) -> None:
    video, track, new, frame = p["video_id"], p["track_id"], p["new_track_id"], p["frame"]
    for table in _INPUTS:
        con.execute(f"UPDATE {table} SET track_id = ? WHERE video_id = ? AND track_id = ? AND "
                    "frame >= ?", [new, video, track, frame])
    con.execute("""INSERT INTO track_lineage SELECT video_id, ?, origin_track_id, track_id, ?
        FROM track_lineage WHERE video_id = ? AND track_id = ? ON CONFLICT DO NOTHING""",
                [new, frame, video, track])
    # Both parts are the animal that was given the size.
    con.execute("""INSERT INTO track_dims SELECT video_id, ?, dims, ? FROM track_dims
        WHERE video_id = ? AND track_id = ? ON CONFLICT DO NOTHING""",
                [new, meta[0], video, track])
    for t in (track, new):
        _rewrite(con, video, t, _state(con, video, t, None), None, None, meta[0])
    _history(con, p, meta, "TrackSplit", {"track": track}, {"tracks": [track, new]})


_WRITES = {
    "BoxesFitted": ("box_fits", "track_lineage", "boxes", "face_labels"),
    "FittingRan": ("video_scale", "frame_scale", "box_fits", "boxes", "face_labels"),
    "BoxSet": ("box_edits", "boxes", "face_labels", "history"),
    "TrackDimsSet": ("track_dims", "boxes", "face_labels", "history"),
    "KeyframeSet": ("keyframes", "boxes", "face_labels", "history"),
    "FacesLabelled": ("face_keys", "boxes", "face_labels", "history"),
    "BoxReviewed": ("reviews", "boxes", "history"),
}
"""The tables each handler writes (the snapshot refreshes only those); tests check it."""

_HANDLERS = {"BoxesFitted": _fitted, "FittingRan": _fitting_ran, "BoxSet": _box_set,
             "KeyframeSet": _keyframe_set, "FacesLabelled": _faces, "BoxReviewed": _reviewed,
             "TracksMerged": _merged, "TrackSplit": _split, "TrackDimsSet": _track_dims_set}
