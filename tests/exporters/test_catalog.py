"""The catalog export, read back the way its users read it: the DuckDB file from a fresh
process that imports nothing but duckdb (from the catalog folder, from elsewhere with
file_search_path, after the folder moved), polars and pyarrow.dataset on the Parquet, and
the row counts, types and rows against the store's own views."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import polars as pl
import pyarrow.dataset as ds
import pytest

from exporters.catalog import (
    DATABASE,
    EXPORTED_TABLES,
    INTERNAL_TABLES,
    MANIFEST,
    RULES,
    SELECTION_RULES,
    SELECTION_VIEW,
    export_catalog,
    open_catalog,
)
from store import QueryError
from wildlift.errors import InputError
from wildlift.service import append_file, open_for_reading

QUERY = ("select video_id, track_id, frame from face_visibility "
         "where face = 'left' and grade = 'A'")
REQUIRED = {"videos", "frames", "detections", "tracklets", "rt_runs", "boxes", "face_labels",
            "history", "track_lineage", "video_scale", "frame_scale", "face_visibility",
            "coverage",
            "face_summary",
            "exemplars", "frame_viewpoints", "viewpoint_suggestions", "viewpoint_runs", "notes",
            "imported_tracks", "track_imports"}

# Run in a fresh interpreter: isolated (-I: no cwd, PYTHONPATH or user site on sys.path),
# importing duckdb and the standard library only.
FRESH = """
import json, sys
import duckdb
con = duckdb.connect(sys.argv[1], read_only=True)
for statement in sys.argv[3:]:
    con.execute(statement)
rows = con.sql(sys.argv[2]).fetchall()
ours = sorted(m for m in sys.modules if m.split(".")[0] in ("wildlift", "exporters", "store"))
print(json.dumps({"rows": [list(r) for r in rows], "modules": ours}))
"""


def fresh_query(cwd: Path, database: str, query: str, *setup: str) -> list[list]:
    done = subprocess.run([sys.executable, "-I", "-c", FRESH, database, query, *setup],
                          cwd=cwd, capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["modules"] == []
    return out["rows"]


def store_rows(store: Path, query: str) -> list[list]:
    with open_for_reading(store) as opened:
        return [list(r.values()) for r in opened.query(query).to_pylist()]


def _comparable(value):
    if isinstance(value, float) and math.isnan(value):
        return "NaN"
    if isinstance(value, list):
        return [_comparable(v) for v in value]
    return value


@pytest.fixture(scope="module")
def catalog(survey, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("catalog") / "catalog"
    export_catalog(survey.store, out)
    return out


@pytest.mark.slow
def test_the_acceptance_query_runs_from_the_catalog_folder(survey, catalog):
    rows = fresh_query(catalog, DATABASE, QUERY)
    expected = store_rows(survey.store, QUERY)
    assert expected, "the survey should have a left flank graded A"
    assert sorted(rows) == sorted(expected)


@pytest.mark.slow
def test_another_working_directory_needs_file_search_path(survey, catalog, tmp_path):
    database = str(catalog / DATABASE)
    done = subprocess.run([sys.executable, "-I", "-c", FRESH, database, QUERY], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode != 0 and "No files found" in done.stderr
    rows = fresh_query(tmp_path, database, QUERY, f"SET file_search_path = '{catalog}'")
    assert sorted(rows) == sorted(store_rows(survey.store, QUERY))
    with open_catalog(catalog) as con:  # the Python helper sets it for you
        assert sorted(list(r) for r in con.sql(QUERY).fetchall()) == sorted(rows)


@pytest.mark.slow
def test_the_manifest_counts_every_views_rows(survey, catalog):
    manifest = json.loads((catalog / MANIFEST).read_text())
    assert manifest["format"] == "wildlift-catalog" and manifest["version"] == 2
    assert manifest["selection"] == {"filtered": False, "where": None, "only_reviewed": False,
                                     "videos": ["herd"], "rules": {}}
    with open_for_reading(survey.store) as opened:
        assert manifest["store_position"] == opened.head_position()
        counts = {t: opened.query(f"SELECT count(*) AS n FROM {t}").to_pylist()[0]["n"]
                  for t in EXPORTED_TABLES}
    assert set(manifest["tables"]) == set(EXPORTED_TABLES) == REQUIRED
    assert not set(INTERNAL_TABLES) & set(manifest["tables"])
    assert {t: e["rows"] for t, e in manifest["tables"].items()} == counts
    assert counts["boxes"] > 0 and counts["notes"] == 0
    boxes = manifest["tables"]["boxes"]
    assert boxes["partitioned_by"] == ["video_id"] and boxes["path"] == "boxes/*/*.parquet"
    assert boxes["files"] == ["boxes/video_id=herd/part-0.parquet"]
    columns = {c["name"]: c for c in boxes["columns"]}
    assert columns["cx"]["type"] == "DOUBLE" and columns["cx"]["description"]
    assert columns["video_id"]["type"] == "VARCHAR"
    grade = {c["name"]: c for c in manifest["tables"]["face_visibility"]["columns"]}["grade"]
    assert grade["description"]
    # A view without rows has no partition to name: one file, every column in it.
    assert manifest["tables"]["notes"]["partitioned_by"] == []
    assert (catalog / "notes" / "part-0.parquet").is_file()
    text = (catalog / MANIFEST).read_text()
    assert text == json.dumps(manifest, indent=2, sort_keys=True) + "\n"


@pytest.mark.slow
def test_every_view_holds_the_stores_rows_and_types(survey, catalog):
    with open_for_reading(survey.store) as opened, open_catalog(catalog) as con:
        for table in EXPORTED_TABLES:
            want = opened.query(f"DESCRIBE {table}").to_pylist()
            got = con.sql(f"DESCRIBE {table}").fetchall()
            assert [(r["column_name"], r["column_type"]) for r in want] == [
                (r[0], r[1]) for r in got], table
            expected = [_comparable(list(r.values())) for r in
                        opened.query(f"SELECT * FROM {table} ORDER BY ALL").to_pylist()]
            rows = [_comparable(list(r)) for r in
                    con.sql(f"SELECT * FROM {table} ORDER BY ALL").fetchall()]
            assert rows == expected, table
        comments = con.sql("SELECT comment FROM duckdb_columns() WHERE table_name = 'boxes' "
                           "AND column_name = 'reviewed'").fetchall()
        assert comments[0][0]


@pytest.mark.slow
def test_polars_and_pyarrow_read_the_boxes(survey, catalog):
    n = json.loads((catalog / MANIFEST).read_text())["tables"]["boxes"]["rows"]
    frame = pl.read_parquet(catalog / "boxes" / "**" / "*.parquet", hive_partitioning=True)
    assert frame.height == n and set(frame["video_id"].to_list()) == {"herd"}
    assert {"track_id", "frame", "cx", "qw", "reviewed"} <= set(frame.columns)
    table = ds.dataset(catalog / "boxes", partitioning="hive").to_table()
    assert table.num_rows == n and set(table.column("video_id").to_pylist()) == {"herd"}
    notes = ds.dataset(catalog / "notes", partitioning="hive").to_table()
    assert notes.num_rows == 0 and "text" in notes.column_names
    # Rows in the stable order: track, then frame.
    keys = list(zip(frame["track_id"].to_list(), frame["frame"].to_list(), strict=True))
    assert keys == sorted(keys)


@pytest.mark.slow
def test_the_same_store_gives_the_same_bytes_and_the_folder_moves(survey, catalog, tmp_path):
    again = tmp_path / "again"
    export_catalog(survey.store, again)
    parquet = sorted(p.relative_to(catalog) for p in catalog.rglob("*.parquet"))
    assert parquet == sorted(p.relative_to(again) for p in again.rglob("*.parquet"))
    assert len(parquet) == len(EXPORTED_TABLES)
    for rel in parquet:
        assert (catalog / rel).read_bytes() == (again / rel).read_bytes(), rel
    assert (catalog / MANIFEST).read_bytes() == (again / MANIFEST).read_bytes()
    moved = tmp_path / "elsewhere" / "renamed"
    moved.parent.mkdir()
    shutil.move(again, moved)
    assert not again.exists()
    rows = fresh_query(moved, DATABASE, QUERY)
    assert sorted(rows) == sorted(store_rows(survey.store, QUERY))
    assert fresh_query(moved, DATABASE, "SELECT count(*) FROM boxes")[0][0] > 0


@pytest.mark.slow
def test_rows_partition_by_video_and_ids_stay_strings(survey, tmp_path):
    store = tmp_path / "store"
    shutil.copytree(survey.store, store)
    for video, texts in (("herd", ["limps"]), ("0068", ["far", "near"])):
        lines = [json.dumps({"event_type": "NoteAdded", "schema_version": 1,
                             "payload": {"video_id": video, "text": t}}) for t in texts]
        (tmp_path / f"{video}.jsonl").write_text("\n".join(lines) + "\n")
        append_file(store, f"video:{video}", tmp_path / f"{video}.jsonl", None)
    out = tmp_path / "catalog"
    export_catalog(store, out)
    notes = json.loads((out / MANIFEST).read_text())["tables"]["notes"]
    assert notes["partitioned_by"] == ["video_id"] and notes["rows"] == 3
    assert notes["files"] == ["notes/video_id=0068/part-0.parquet",
                              "notes/video_id=herd/part-0.parquet"]
    rows = fresh_query(out, DATABASE, "SELECT video_id, text FROM notes ORDER BY ALL")
    assert rows == [["0068", "far"], ["0068", "near"], ["herd", "limps"]]
    frame = pl.read_parquet(out / "notes" / "**" / "*.parquet", hive_partitioning=True,
                            hive_schema={"video_id": pl.String})
    assert sorted(frame["video_id"].to_list()) == ["0068", "0068", "herd"]
    # --video keeps that video's rows of every view (0068 has notes but is no video).
    only = tmp_path / "only"
    export_catalog(store, only, videos=["herd"])
    assert fresh_query(only, DATABASE, "SELECT video_id, text FROM notes") == [["herd", "limps"]]


@pytest.mark.slow
def test_videos_select_and_bad_requests_fail(survey, tmp_path):
    result = export_catalog(survey.store, tmp_path / "one", videos=["herd"])
    assert result.n_videos == 1 and result.n_boxes > 0
    assert (tmp_path / "one" / DATABASE) in result.files
    with pytest.raises(InputError, match="not in the store"):
        export_catalog(survey.store, tmp_path / "two", videos=["nope"])
    assert not (tmp_path / "two").exists()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "old.txt").write_text("x")
    with pytest.raises(InputError, match="not an empty folder"):
        export_catalog(survey.store, tmp_path / "full")
    with pytest.raises(InputError, match="not a catalog"):
        open_catalog(tmp_path)


LEFT_A = "fv.face = 'left' AND fv.grade = 'A'"


def test_every_view_has_a_selection_rule():
    assert set(SELECTION_RULES) == set(EXPORTED_TABLES)
    assert set(SELECTION_RULES.values()) <= set(RULES)


def _keys(rows: list[list], n: int) -> set[tuple]:
    return {tuple(r[:n]) for r in rows}


@pytest.mark.slow
def test_where_keeps_the_selected_boxes_rows_and_records_the_predicate(survey, tmp_path):
    out = tmp_path / "left-a"
    result = export_catalog(survey.store, out, where=LEFT_A)
    # What the store says the predicate selects, asked independently: a box with a left
    # flank graded A, never a rejected one.
    picked = store_rows(survey.store, "SELECT DISTINCT fv.video_id, fv.track_id, fv.frame "
                        "FROM face_visibility fv JOIN boxes b USING (video_id, track_id, frame) "
                        f"WHERE {LEFT_A} AND b.reviewed IS DISTINCT FROM 'rejected'")
    boxes = _keys(picked, 3)
    tracks = {b[:2] for b in boxes}
    frames = {(b[0], b[2]) for b in boxes}
    assert boxes and len(tracks) < 7 and result.n_boxes == len(boxes)

    def catalog(sql: str) -> list[list]:
        return fresh_query(out, DATABASE, sql)

    assert _keys(catalog("SELECT video_id, track_id, frame FROM boxes"), 3) == boxes
    for table in ("face_labels", "frame_viewpoints", "exemplars"):
        assert _keys(catalog(f"SELECT video_id, track_id, frame FROM {table}"), 3) <= boxes
    # A selected box keeps all its faces, not only the left one.
    faces = catalog("SELECT video_id, track_id, frame, face FROM face_visibility")
    assert _keys(faces, 3) == boxes and len(faces) == 5 * len(boxes)
    for table in ("coverage", "face_summary", "track_lineage", "tracklets"):
        assert _keys(catalog(f"SELECT video_id, track_id FROM {table}"), 2) == tracks, table
    assert _keys(catalog("SELECT video_id, frame FROM frames"), 2) == frames
    # Every detection of the selected frames: the other animals in them are there too.
    with_masks = store_rows(survey.store, "SELECT video_id, frame, det_id FROM detections")
    assert sorted(catalog("SELECT video_id, frame, det_id FROM detections")) == sorted(
        r for r in with_masks if tuple(r[:2]) in frames)
    assert catalog("SELECT video_id FROM videos") == [["herd"]]
    assert sorted(catalog(QUERY)) == sorted(store_rows(survey.store, QUERY))
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["selection"]["filtered"] is True
    assert manifest["selection"]["where"] == LEFT_A
    assert set(manifest["selection"]["rules"]) == set(EXPORTED_TABLES)
    assert manifest["tables"]["boxes"]["rows"] == len(boxes)
    assert catalog(f"SELECT * FROM {SELECTION_VIEW}") == [
        [True, LEFT_A, False, ["herd"], manifest["store_position"]]]
    full = tmp_path / "full"
    export_catalog(survey.store, full)
    assert fresh_query(full, DATABASE, f"SELECT filtered, \"where\" FROM {SELECTION_VIEW}"
                       ) == [[False, None]]


@pytest.mark.slow
def test_only_reviewed_keeps_the_reviewed_boxes_history(survey, tmp_path):
    export_catalog(survey.store, tmp_path / "reviewed", only_reviewed=True)
    rows = fresh_query(tmp_path / "reviewed", DATABASE,
                       "SELECT track_id, frame FROM boxes ORDER BY ALL")
    assert rows == sorted([list(survey.edited), list(survey.accepted)])
    history = fresh_query(tmp_path / "reviewed", DATABASE,
                          "SELECT track_id, frame, event_type FROM history ORDER BY ALL")
    # The rejected box's review is not theirs.
    assert history == sorted([[*survey.edited, "BoxSet"], [*survey.accepted, "BoxReviewed"]])


@pytest.mark.slow
def test_a_bad_where_writes_nothing(survey, tmp_path):
    with pytest.raises(InputError, match="one SQL predicate"):
        export_catalog(survey.store, tmp_path / "a", where="1 = 1; DROP TABLE boxes")
    with pytest.raises(QueryError):
        export_catalog(survey.store, tmp_path / "b", where="b.no_such_column = 1")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
