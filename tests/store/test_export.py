"""The log as a Parquet dataset: read back by DuckDB and by Polars, independently."""

from __future__ import annotations

import duckdb
import polars as pl
import pytest
from support.events import counter, messages

from store import StoreError


def test_export_is_partitioned_and_readable_by_duckdb_and_polars(store, tmp_path):
    store.append("chat:v1", messages(3))
    store.append("count:v1", [counter(1, version=1)])
    store.append("chat:v2", messages(2))
    out = tmp_path / "log"
    report = store.export_parquet(out)
    assert report.n_events == 6
    folders = sorted(str(p.parent.relative_to(out)) for p in report.files)
    assert folders == ["kind=chat/key=v1", "kind=chat/key=v2", "kind=count/key=v1"]

    rows = duckdb.sql(
        f"SELECT global_position, stream_id, kind, key, schema_version, payload "
        f"FROM read_parquet('{out}/**/*.parquet', hive_partitioning=true) "
        f"ORDER BY global_position"
    ).fetchall()
    log = store.read(upcast=False)
    assert [(r[0], r[1], r[4]) for r in rows] == [
        (e.global_position, e.stream_id, e.schema_version) for e in log
    ]
    assert rows[3][2:4] == ("count", "v1") and rows[3][4] == 1  # stored version, not upcast

    frame = pl.scan_parquet(out / "**" / "*.parquet", hive_partitioning=True).collect()
    assert frame.height == 6
    assert sorted(frame["event_id"].to_list()) == sorted(str(e.event_id) for e in log)
    assert set(frame["kind"].to_list()) == {"chat", "count"}


def test_export_refuses_a_non_empty_folder(store, tmp_path):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(StoreError, match="not an empty folder"):
        store.export_parquet(out)
    assert (out / "keep.txt").read_text() == "mine"


def test_export_of_an_empty_log_writes_nothing(store, tmp_path):
    assert store.export_parquet(tmp_path / "empty").n_events == 0
