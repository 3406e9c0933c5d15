"""The I/O shell behind the store commands: one function per command.

How the store is opened, read and appended to is `wildlift.session`'s: writes go to the
database, or to the inbox while another process holds it; reads open it for writing if
they can (bringing the views up to date), else read-only, else the snapshot that the
holding process keeps in ``views/``.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import uuid
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

import orjson

from store import (
    AppendBatch,
    IngestReport,
    NewEvent,
    Store,
    StoreError,
    StoreLockedError,
    VerifyReport,
    tables_read,
)
from store.base import UTC
from store.export import ExportReport
from wildlift.errors import InputError

# The session's openers, also the store commands' own (tests and scripts use them here).
from wildlift.session import INBOX_WAIT_S as INBOX_WAIT_S
from wildlift.session import WRITE_WAIT_S as WRITE_WAIT_S
from wildlift.session import AppendOutcome, Session, open_for_reading, open_store
from wildlift.session import default_actor as default_actor
from wildlift.session import init_store as init_store
from wildlift.views.viewpoint import VIEWPOINT_VIEWS, stale_videos

_JSONL_KEYS = {
    "event_type",
    "schema_version",
    "payload",
    "event_id",
    "actor",
    "correlation_id",
    "causation_id",
}


def read_jsonl(file: Path) -> list[NewEvent]:
    """Events from a JSONL file, one per line; any bad line fails the whole file."""
    try:
        lines = file.read_bytes().splitlines()
    except OSError as error:
        raise InputError(f"{file}: cannot read ({error.strerror})") from None
    events = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        where = f"{file}:{number}"
        try:
            record = orjson.loads(line)
        except orjson.JSONDecodeError as error:
            raise InputError(f"{where}: not JSON ({error})") from None
        if not isinstance(record, dict):
            raise InputError(f"{where}: each line must be a JSON object")
        unknown = sorted(set(record) - _JSONL_KEYS)
        missing = sorted({"event_type", "schema_version", "payload"} - set(record))
        if unknown or missing:
            raise InputError(
                f"{where}: "
                + (f"unknown keys {unknown} " if unknown else "")
                + (f"missing keys {missing}" if missing else "")
            )
        try:
            event_id = uuid.UUID(record["event_id"]) if "event_id" in record else None
            events.append(
                NewEvent(
                    event_type=record["event_type"],
                    schema_version=record["schema_version"],
                    payload=record["payload"],
                    actor=record.get("actor"),
                    correlation_id=record.get("correlation_id"),
                    causation_id=record.get("causation_id"),
                    **({"event_id": event_id} if event_id else {}),
                )
            )
        except (ValueError, TypeError, AttributeError) as error:
            raise InputError(f"{where}: {error}") from None
    if not events:
        raise InputError(f"{file}: no events")
    return events


def append(path: Path, batches: Sequence[AppendBatch], *, wait_s: float = 0.0
           ) -> AppendOutcome:
    """`Session.append` of one call: the database, or the inbox while another process
    holds it."""
    return Session.open(path).append(batches, wait_s=wait_s)


def append_file(
    path: Path, stream_id: str, file: Path, expected_version: int | None
) -> AppendOutcome:
    """Append a JSONL file's events to one stream, atomically."""
    events = read_jsonl(file)
    try:
        batch = AppendBatch(stream_id=stream_id, events=events, expected_version=expected_version)
    except ValueError as error:
        raise InputError(str(error)) from None
    return append(path, [batch])


def parse_as_of(value: str | None) -> dict[str, Any]:
    """``--as-of``: a global position, or an ISO time (UTC unless it says otherwise)."""
    if value is None:
        return {}
    if value.isdigit():
        return {"until": int(value)}
    try:
        when = dt.datetime.fromisoformat(value)
    except ValueError:
        raise InputError(f"--as-of {value!r} is neither a position nor an ISO time") from None
    return {"until_time": when if when.tzinfo else when.replace(tzinfo=UTC)}


def read_log(
    path: Path, *, stream_id: str | None, start: int, as_of: str | None, limit: int | None
) -> tuple[list[dict[str, Any]], dt.timedelta | None]:
    """Log records (JSON-ready) from position ``start`` on, and the snapshot age if any."""
    where = parse_as_of(as_of)
    with open_for_reading(path) as store:
        table = store.read_arrow(stream_id=stream_id, after=max(start - 1, 0), limit=limit, **where)
        age = store.snapshot_age
    rows = table.to_pylist()
    for row in rows:
        row["payload"] = orjson.loads(row["payload"])
        row["recorded_at"] = row["recorded_at"].isoformat()
    return rows, age


def stats(path: Path) -> dict[str, Any]:
    with open_for_reading(path) as store:
        return store.stats()


def verify(path: Path) -> VerifyReport:
    with open_store(path) as store:
        return store.verify()


def ingest(path: Path) -> IngestReport:
    try:
        store = open_store(path)
    except StoreLockedError as locked:
        raise StoreError(
            f"{path} is held by process {locked.pid}; the holder ingests the inbox, "
            "or run this again once it has stopped"
        ) from None
    with store:
        return store.ingest_inbox()


def export_parquet(path: Path, out: Path) -> tuple[ExportReport, dt.timedelta | None]:
    with open_for_reading(path) as store:
        return store.export_parquet(out, labels=("kind", "video")), store.snapshot_age


@dataclasses.dataclass(frozen=True, slots=True)
class QueryResult:
    columns: list[str]
    rows: list[list[Any]]
    snapshot_age: dt.timedelta | None
    """The age of the snapshot read (None when the database was read)."""
    notes: list[str]
    """What the reader should know about the rows (stale views), one line each."""


def query(path: Path, sql: str, as_of: str | None = None) -> QueryResult:
    """Run one read-only statement; note the views it read that are stale."""
    where = parse_as_of(as_of)
    with open_for_reading(path) as store:
        table = store.query(sql, **where)
        rows = [list(row) for row in zip(*(c.to_pylist() for c in table.columns), strict=True)]
        notes = [] if where else stale_notes(store, path, tables_read(sql))
        return QueryResult(table.column_names, rows, store.snapshot_age, notes)


def viewpoint_notes(path: Path, video_ids: Collection[str] = ()) -> list[str]:
    """`stale_notes` for a command that reads the viewpoint views (the exports)."""
    with open_for_reading(path) as store:
        return stale_notes(store, path, VIEWPOINT_VIEWS, video_ids)


def stale_notes(opened: Store, path: Path, tables: Collection[str],
                video_ids: Collection[str] = ()) -> list[str]:
    """A line for each video (of ``video_ids``, default all) whose viewpoint views are older
    than its boxes, when ``tables`` include a viewpoint view."""
    if not set(tables) & set(VIEWPOINT_VIEWS):
        return []
    return [f"the viewpoint views of video {v['video_id']!r} are from before its boxes "
            f"changed (run at position {v['as_of_position']}, boxes changed at "
            f"{v['boxes_changed_at']}): `wildlift viewpoints --store {path} {v['video_id']}` "
            "or `wildlift run` brings them up to date" for v in stale_videos(opened)
            if not video_ids or v["video_id"] in video_ids]
