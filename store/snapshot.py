"""Parquet snapshots in ``views/`` for readers that find the database held.

The writer appends a Parquet part per refresh with the log's new rows and rewrites
the parts of the projection tables that changed (a table is one file, or a file per value
of its projector's `partition_key`); ``views/manifest.json`` (replaced atomically, last)
names the files that make up one consistent snapshot. A reader opens the manifest and gets an
in-memory DuckDB with ``events``, ``streams`` and the tables, and says how old it is.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import json
import os
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import duckdb

from store.base import UTC, CommitRequest
from store.duckdb_backend import DuckDBRecorder, SqlRecorder
from store.errors import StoreError, StoreFormatError
from store.fsutil import atomic_writer, fsync_dir
from store.schemas import SchemaRegistry

if TYPE_CHECKING:
    from store.projections import Changes

SNAPSHOT_FORMAT = "event-store-snapshot/2"
_FORMATS = ("event-store-snapshot/1", SNAPSHOT_FORMAT)  # 1: one file per table
_MAX_PARTS = 32
SUPERSEDED_GRACE_S = 60.0
"""How long files of a replaced snapshot stay for readers that still use them."""


@dataclasses.dataclass(frozen=True, slots=True)
class TableFiles:
    """The files of one table in a snapshot."""

    key: str | None
    """The column it is split by (None: one file)."""
    parts: dict[str, str]
    """``{key value: file}`` relative to ``views/`` (``{"": file}`` for one file, or for
    a split table without rows)."""


@dataclasses.dataclass(frozen=True, kw_only=True, slots=True)
class Manifest:
    """One consistent snapshot."""

    position: int
    """The log's head when it was taken."""
    written_at: dt.datetime
    log_parts: tuple[str, ...]
    """Parquet files, relative to ``views/``, holding positions 1..position."""
    tables: dict[str, TableFiles]
    """The files of each projection table (and ``streams``)."""
    projections: dict[str, int]
    """Position each projection had reached."""

    def to_json(self) -> dict[str, Any]:
        return {
            "format": SNAPSHOT_FORMAT,
            "position": self.position,
            "written_at": self.written_at.isoformat(),
            "log_parts": list(self.log_parts),
            "tables": {name: {"key": files.key, "parts": dict(sorted(files.parts.items()))}
                       for name, files in sorted(self.tables.items())},
            "projections": dict(sorted(self.projections.items())),
        }

    @classmethod
    def load(cls, views: Path) -> Manifest | None:
        path = views / "manifest.json"
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as error:
            raise StoreFormatError(f"{path}: unreadable snapshot manifest ({error})") from None
        if data.get("format") not in _FORMATS:
            raise StoreFormatError(f"{path}: unknown snapshot format {data.get('format')!r}")
        tables = {name: TableFiles(None, {"": entry}) if isinstance(entry, str)
                  else TableFiles(entry["key"], dict(entry["parts"]))
                  for name, entry in data["tables"].items()}
        return cls(
            position=int(data["position"]),
            written_at=dt.datetime.fromisoformat(data["written_at"]),
            log_parts=tuple(data["log_parts"]),
            tables=tables,
            projections={k: int(v) for k, v in data["projections"].items()},
        )


def sql_path(path: Path) -> str:
    """A path as an SQL string literal."""
    return "'" + str(path).replace("'", "''") + "'"


def _copy_to(cur: duckdb.DuckDBPyConnection, sql: str, final: Path) -> int:
    """COPY a query to Parquet at ``final``, atomically and durably; the rows written."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".tmp-{os.getpid()}-{final.name}"
    (written,) = cur.execute(f"COPY ({sql}) TO {sql_path(tmp)} (FORMAT parquet)").fetchall()[0]
    with open(tmp, "rb") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, final)
    return int(written)


def write_snapshot(
    views: Path,
    recorder: DuckDBRecorder,
    tables: list[str],
    projections: dict[str, int],
    *,
    changed: Callable[[], Changes] | None = None,
    keys: dict[str, str] | None = None,
) -> Manifest:
    """Bring ``views/`` up to the log's head; returns the new manifest.

    ``changed`` says what changed since the previous snapshot (``{table: key values, or
    None for all of it}``); it is called under the writer's lock as the snapshot's read
    transaction begins, so nothing can change in between. A table it does not name keeps
    its files, and of a table split by ``keys[table]`` (a column) only the named values'
    files are rewritten, so a refresh costs what the commits since the last one changed
    (``changed`` None: rewrite everything).
    """
    keys = keys or {}
    old = Manifest.load(views)
    cur = recorder.cursor()
    try:
        # One read transaction: the log part, streams and tables all see the same commit.
        with recorder.write_lock:
            cur.execute("BEGIN TRANSACTION")
            head = cur.execute("SELECT position FROM meta.log_head WHERE id = 1"
                               ).fetchall()[0][0]
            fresh = None if changed is None else changed()
        parts = list(old.log_parts) if old else []
        start = old.position if old else 0
        if head > start:
            name = f"log/part-{start + 1:012d}-{head:012d}.parquet"
            _copy_to(
                cur,
                f"SELECT * FROM events WHERE global_position > {start} "
                f"AND global_position <= {head} ORDER BY global_position",
                views / name,
            )
            parts.append(name)
        if len(parts) > _MAX_PARTS:
            name = f"log/part-{1:012d}-{head:012d}.parquet"
            _copy_to(
                cur,
                f"SELECT * FROM events WHERE global_position <= {head} ORDER BY global_position",
                views / name,
            )
            parts = [name]
        files = {}
        for table in ["streams", *tables]:
            kept = old.tables.get(table) if old else None
            present = kept is not None and all((views / f).exists() for f in kept.parts.values())
            moved = table == "streams" and head != (old.position if old else -1)
            if present and fresh is not None and table not in fresh and not moved:
                assert kept is not None
                files[table] = kept
                continue
            key = keys.get(table)
            if key is not None and key not in _columns(cur, table):
                key = None
            if key is None:
                files[table] = TableFiles(None, {"": _write_part(cur, views, table, None, head)})
                continue
            change = fresh.get(table) if fresh is not None and present else None
            if change is None or kept is None or kept.key != key:
                values = [r[0] for r in cur.execute(
                    f"SELECT DISTINCT {_quote(key)} FROM {table} ORDER BY 1").fetchall()]
                if None in values:  # rows without a key value: the table stays one file
                    files[table] = TableFiles(None, {"": _write_part(cur, views, table, None,
                                                                     head)})
                    continue
                split: dict[str, str] = {}
            else:
                values = sorted(change)
                split = {v: f for v, f in kept.parts.items() if v != ""}
            for value in values:
                file = _write_part(cur, views, table, (key, value), head)
                if file:
                    split[str(value)] = file
                else:
                    split.pop(str(value), None)
            if not split:  # no rows: one empty file keeps the table's columns
                split[""] = _write_part(cur, views, table, None, head)
            files[table] = TableFiles(key, split)
        cur.execute("COMMIT")
    finally:
        cur.close()
    manifest = Manifest(
        position=head,
        written_at=dt.datetime.now(UTC),
        log_parts=tuple(parts),
        tables=files,
        projections=dict(projections),
    )
    with atomic_writer(views / "manifest.json") as handle:
        handle.write(json.dumps(manifest.to_json(), indent=2).encode())
    _remove_unlisted(views, manifest)
    return manifest


def _quote(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _columns(cur: duckdb.DuckDBPyConnection, table: str) -> list[str]:
    return [r[0] for r in cur.execute(f"SELECT * FROM {table} LIMIT 0").description]


def _write_part(cur: duckdb.DuckDBPyConnection, views: Path, table: str,
                where: tuple[str, Any] | None, head: int) -> str:
    """Write ``table`` (its rows where the column equals the value) to a new file; its
    name relative to ``views``, or "" where there are no such rows (nothing written)."""
    # A fresh name each time: a reader may still have the previous file open.
    name = f"tables/{table}-{head:012d}-{uuid.uuid4().hex[:12]}.parquet"
    if where is None:
        _copy_to(cur, f"SELECT * FROM {table}", views / name)
        return name
    column, value = where
    literal = "'" + str(value).replace("'", "''") + "'"
    written = _copy_to(cur, f"SELECT * FROM {table} WHERE {_quote(column)} = {literal}",
                       views / name)
    if written == 0:
        (views / name).unlink()
        return ""
    return name


def _remove_unlisted(views: Path, manifest: Manifest) -> None:
    """Delete files no manifest has named for ``SUPERSEDED_GRACE_S``.

    A reader that loaded the previous manifest keeps finding its files for that long.
    """
    keep = {views / p for p in manifest.log_parts} | {
        views / f for files in manifest.tables.values() for f in files.parts.values()}
    cutoff = time.time() - SUPERSEDED_GRACE_S
    for folder in (views / "log", views / "tables"):
        folder.mkdir(parents=True, exist_ok=True)
        for path in folder.glob("*.parquet"):
            if path not in keep and path.stat().st_mtime < cutoff:
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()
        fsync_dir(folder)


class SnapshotReader(SqlRecorder):
    """The log and views as of the last snapshot, read-only."""

    def __init__(self, views: Path, schemas: SchemaRegistry) -> None:
        super().__init__(schemas)
        for attempt in range(3):
            manifest = Manifest.load(views)
            if manifest is None:
                raise StoreError(f"{views} holds no snapshot yet")
            try:
                self._con = self._open(views, manifest)
                break
            except duckdb.IOException:  # a reader slower than the grace period: reload
                if attempt == 2:
                    raise StoreError(f"{views} keeps changing under this reader") from None
        self.manifest = manifest

    @staticmethod
    def _open(views: Path, manifest: Manifest) -> duckdb.DuckDBPyConnection:
        con = duckdb.connect()
        con.execute("SET TimeZone = 'UTC'")
        parts = ", ".join(sql_path(views / p) for p in manifest.log_parts)
        if parts:
            con.execute(f"CREATE VIEW events AS SELECT * FROM read_parquet([{parts}])")
        else:
            con.execute(
                "CREATE TABLE events (global_position BIGINT, event_id UUID, stream_id VARCHAR, "
                "stream_version BIGINT, event_type VARCHAR, schema_version INTEGER, payload JSON, "
                "actor VARCHAR, recorded_at TIMESTAMPTZ, correlation_id VARCHAR, "
                "causation_id VARCHAR)"
            )
        for table, files in manifest.tables.items():
            listed = ", ".join(sql_path(views / f) for f in files.parts.values())
            con.execute(f"CREATE VIEW {table} AS SELECT * FROM read_parquet([{listed}])")
        return con

    @property
    def age(self) -> dt.timedelta:
        """How long ago the snapshot was written."""
        return dt.datetime.now(UTC) - self.manifest.written_at

    def cursor(self) -> duckdb.DuckDBPyConnection:
        with self._write_lock:
            return self._con.cursor()

    def _commit_requests(self, group: list[CommitRequest]) -> None:
        raise StoreError("a snapshot is read-only")

    def head_position(self) -> int:
        return self.manifest.position

    def close(self) -> None:
        self._con.close()
