"""The I/O shell behind the CLI: one function per command, store configured for WildLIFT.

Commands that write open the database for writing; when another process holds it they
write an inbox segment instead and say so. Commands that read open it for writing if
they can (bringing the views up to date), else read-only, else read the snapshot that
the holding process keeps in ``views/``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import getpass
import threading
import uuid
from collections.abc import Collection, Iterator, Sequence
from pathlib import Path
from typing import Any

import orjson

from store import (
    AppendBatch,
    AppendResult,
    IngestReport,
    NewEvent,
    SegmentRejectedError,
    Store,
    StoreError,
    StoreLockedError,
    VerifyReport,
    await_segment,
    tables_read,
    write_segment,
)
from store.base import UTC
from store.directory import MARKER
from store.export import ExportReport
from wildlift.errors import InputError
from wildlift.registry import schema_registry
from wildlift.views import projectors
from wildlift.views.viewpoint import VIEWPOINT_VIEWS, stale_videos

WRITE_WAIT_S = 2.0
"""How long a writing command waits for a database held by a short-lived reader."""

_JSONL_KEYS = {
    "event_type",
    "schema_version",
    "payload",
    "event_id",
    "actor",
    "correlation_id",
    "causation_id",
}


def default_actor() -> str:
    try:
        return f"user:{getpass.getuser()}"
    except (KeyError, OSError):
        return "user:unknown"


def init_store(path: Path) -> bool:
    """Create a store at ``path``; False if it already is one."""
    if (path / MARKER).exists():
        return False
    Store.init(
        path, schema_registry(), projectors=projectors(), default_actor=default_actor()
    ).close()
    return True


_HELD: dict[Path, Store] = {}
_HELD_LOCK = threading.RLock()


class _Lent:
    """A held store lent to one service call: every use runs under the holder's lock, and
    closing it (the call's ``with``) leaves the store open for the next call."""

    def __init__(self, store: Store) -> None:
        self._store = store

    def __getattr__(self, name: str) -> Any:
        attribute = getattr(self._store, name)
        if not callable(attribute):
            return attribute

        def locked(*args: Any, **kwargs: Any) -> Any:
            with _HELD_LOCK:
                return attribute(*args, **kwargs)

        return locked

    def __enter__(self) -> _Lent:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def close(self) -> None:
        """Nothing: the holder closes the store."""


@contextlib.contextmanager
def holding(path: Path) -> Iterator[Store]:
    """Keep the store open for writing for as long as this process serves it (the
    annotation server): every `open_store` / `open_for_reading` of the same path in this
    process is then lent this store, so a service call costs its statements, not an open,
    a catch-up and a snapshot each. Calls from several threads are serialised; the store's
    background thread ingests the inbox and refreshes the snapshot meanwhile."""
    key = Path(path).resolve()
    with _HELD_LOCK:
        if key in _HELD:
            raise InputError(f"{path}: this process already holds the store")
        store = open_store(path)
        _HELD[key] = store
    # Other processes' edits arrive through the inbox, and their reads through the
    # snapshot: the store's own background thread keeps both moving while it is held.
    store.start_background()
    try:
        yield store
    finally:
        with _HELD_LOCK:
            del _HELD[key]
            store.close()


def is_held(path: Path) -> bool:
    """Whether this process holds the store at ``path`` (see `holding`)."""
    return Path(path).resolve() in _HELD


def open_store(path: Path, *, wait_s: float = WRITE_WAIT_S) -> Store:
    """Open for writing (the caller closes it); lent if this process holds it."""
    held = _HELD.get(Path(path).resolve())
    if held is not None:
        return _Lent(held)  # type: ignore[return-value]  # a Store in all but closing
    return Store.open(
        path,
        schema_registry(),
        projectors=projectors(),
        wait_s=wait_s,
        default_actor=default_actor(),
    )


def open_for_reading(path: Path) -> Store:
    """Writable if free (views caught up), else read-only, else the snapshot."""
    if Path(path).resolve() in _HELD:
        return open_store(path)
    try:
        return open_store(path, wait_s=0.0)
    except StoreLockedError:
        return Store.open(
            path,
            schema_registry(),
            projectors=projectors(),
            read_only=True,
            snapshot_fallback=True,
        )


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


INBOX_WAIT_S = 5.0
"""How long an edit waits for the process holding the store to take its inbox segment
(the box tool takes the inbox every second)."""


@dataclasses.dataclass(frozen=True, slots=True)
class AppendOutcome:
    """Where an append went."""

    results: list[AppendResult] | None
    """What each batch did, when this process could write the database."""
    segment: Path | None = None
    """The inbox segment written instead, when another process held the database."""
    held_by: int | None = None
    ingested: bool = False
    """Whether the holder committed the segment within the wait."""


def append(path: Path, batches: Sequence[AppendBatch], *, wait_s: float = 0.0
           ) -> AppendOutcome:
    """Append ``batches`` in one transaction, or, while another process holds the database,
    as one inbox segment that the holder commits in one transaction; waits up to
    ``wait_s`` for that (a `SegmentRejectedError` when the holder sets it aside, e.g. a
    stream moved past the expected version)."""
    try:
        store = open_store(path)
    except StoreLockedError as locked:
        segment = write_segment(Path(path) / "inbox", batches, schema_registry(),
                                default_actor=default_actor())
        try:
            ingested = await_segment(segment, wait_s) if wait_s > 0 else False
        except SegmentRejectedError as rejected:
            raise SegmentRejectedError(rejected.name, rejected.reason,
                                       f"process {locked.pid}, which holds the store,") from None
        return AppendOutcome(None, segment, locked.pid, ingested)
    with store:
        return AppendOutcome(store.append_batches(batches))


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


def stale_notes(opened: Any, path: Path, tables: Collection[str],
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
