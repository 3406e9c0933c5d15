"""Parquet snapshots in ``views/`` for readers that find the database held.

The writer appends a Parquet part per refresh with the log's new rows and rewrites
each projection table; ``views/manifest.json`` (replaced atomically, last) names the
files that make up one consistent snapshot. A reader opens the manifest and gets an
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
from typing import Any

import duckdb

from store.base import UTC, CommitRequest
from store.duckdb_backend import DuckDBRecorder, SqlRecorder
from store.errors import StoreError, StoreFormatError
from store.fsutil import atomic_writer, fsync_dir
from store.schemas import SchemaRegistry

SNAPSHOT_FORMAT = "event-store-snapshot/1"
_MAX_PARTS = 32
SUPERSEDED_GRACE_S = 60.0
"""How long files of a replaced snapshot stay for readers that still use them."""


@dataclasses.dataclass(frozen=True, kw_only=True, slots=True)
class Manifest:
    """One consistent snapshot."""

    position: int
    """The log's head when it was taken."""
    written_at: dt.datetime
    log_parts: tuple[str, ...]
    """Parquet files, relative to ``views/``, holding positions 1..position."""
    tables: dict[str, str]
    """``{table: file}`` of projection tables (and ``streams``)."""
    projections: dict[str, int]
    """Position each projection had reached."""

    def to_json(self) -> dict[str, Any]:
        return {
            "format": SNAPSHOT_FORMAT,
            "position": self.position,
            "written_at": self.written_at.isoformat(),
            "log_parts": list(self.log_parts),
            "tables": dict(sorted(self.tables.items())),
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
        if data.get("format") != SNAPSHOT_FORMAT:
            raise StoreFormatError(f"{path}: unknown snapshot format {data.get('format')!r}")
        return cls(
            position=int(data["position"]),
            written_at=dt.datetime.fromisoformat(data["written_at"]),
            log_parts=tuple(data["log_parts"]),
            tables=dict(data["tables"]),
            projections={k: int(v) for k, v in data["projections"].items()},
        )


def sql_path(path: Path) -> str:
    """A path as an SQL string literal."""
    return "'" + str(path).replace("'", "''") + "'"


def _copy_to(cur: duckdb.DuckDBPyConnection, sql: str, final: Path) -> None:
    """COPY a query to Parquet at ``final``, atomically and durably."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".tmp-{os.getpid()}-{final.name}"
    cur.execute(f"COPY ({sql}) TO {sql_path(tmp)} (FORMAT parquet)")
    with open(tmp, "rb") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, final)


def write_snapshot(
    views: Path,
    recorder: DuckDBRecorder,
    tables: list[str],
    projections: dict[str, int],
    *,
    changed: Callable[[], set[str]] | None = None,
) -> Manifest:
    """Bring ``views/`` up to the log's head; returns the new manifest.

    ``changed`` names the tables that changed since the previous snapshot; it is called
    under the writer's lock as the snapshot's read transaction begins, so nothing can
    change in between. The others keep their files, so a refresh costs what the commits
    since the last one changed (None: rewrite every table).
    """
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
            unchanged = table != "streams" or head == (old.position if old else -1)
            if (kept and fresh is not None and table not in fresh and unchanged
                    and (views / kept).exists()):
                files[table] = kept
                continue
            # A fresh name each time: a reader may still have the previous file open.
            files[table] = f"tables/{table}-{head:012d}-{uuid.uuid4().hex[:8]}.parquet"
            _copy_to(cur, f"SELECT * FROM {table}", views / files[table])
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


def _remove_unlisted(views: Path, manifest: Manifest) -> None:
    """Delete files no manifest has named for ``SUPERSEDED_GRACE_S``.

    A reader that loaded the previous manifest keeps finding its files for that long.
    """
    keep = {views / p for p in manifest.log_parts} | {views / p for p in manifest.tables.values()}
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
        for table, file in manifest.tables.items():
            con.execute(
                f"CREATE VIEW {table} AS SELECT * FROM read_parquet({sql_path(views / file)})"
            )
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
