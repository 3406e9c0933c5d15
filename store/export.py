"""The whole log as a Parquet dataset, readable by DuckDB, Polars, Spark or Trino."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import duckdb

from store.errors import StoreError
from store.snapshot import sql_path

_LABEL_RE = re.compile(r"^[a-z][a-z0-9_]*$")


@dataclasses.dataclass(frozen=True, slots=True)
class ExportReport:
    out: Path
    n_events: int
    files: list[Path]


def export_log(
    con: duckdb.DuckDBPyConnection,
    out: Path,
    *,
    labels: tuple[str, str] = ("kind", "key"),
    until: int | None = None,
) -> ExportReport:
    """Write the log to ``out`` as Hive-partitioned Parquet.

    Partitions are the first two parts of the stream id (``video:v1`` and
    ``track:v1:3`` give ``kind=video/key=v1`` and ``kind=track/key=v1`` with the default
    labels). Rows keep their stored schema versions: this is the log, not a view.
    Event ids are text so that every engine reads them.
    """
    if not all(_LABEL_RE.match(label) for label in labels) or len(set(labels)) != 2:
        raise StoreError(f"partition labels must be two distinct identifiers, got {labels}")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise StoreError(f"{out} exists and is not an empty folder; choose a new one")
    out.mkdir(parents=True, exist_ok=True)
    kind, key = labels
    where = f"WHERE global_position <= {int(until)}" if until is not None else ""
    n = con.execute(f"SELECT count(*) FROM events {where}").fetchall()[0][0]
    if n:
        con.execute(
            f"""COPY (
                SELECT global_position, event_id::VARCHAR AS event_id, stream_id, stream_version,
                       event_type, schema_version, payload::VARCHAR AS payload, actor,
                       recorded_at, correlation_id, causation_id,
                       split_part(stream_id, ':', 1) AS {kind},
                       split_part(stream_id, ':', 2) AS {key}
                FROM events {where} ORDER BY global_position
            ) TO {sql_path(out)} (FORMAT parquet, PARTITION_BY ({kind}, {key}),
                                  OVERWRITE_OR_IGNORE)"""
        )
    return ExportReport(out, n, sorted(out.rglob("*.parquet")))
