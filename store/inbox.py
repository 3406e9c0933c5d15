"""Inbox segments: how processes other than the writer append.

DuckDB lets one process write a database file. Any other process (a batch worker, a
second CLI while the annotation server runs) writes an immutable Parquet segment into
``inbox/`` (temp file, fsync, then ``link`` under its final name); the writer ingests
each segment exactly once, in one transaction with its bookkeeping row. A segment that
conflicts or cannot be read is moved to ``inbox/rejected/`` beside a ``.reason`` file.

Segment names sort by creation time, and a process's own segments strictly increase,
so one writer's batches keep their order.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
import threading
import time
import uuid
from collections.abc import Sequence
from pathlib import Path

import orjson
import pyarrow as pa
import pyarrow.parquet as pq

from store.base import PreparedBatch, prepare_batch
from store.errors import SegmentError
from store.events import AppendBatch, NewEvent
from store.fsutil import atomic_writer
from store.schemas import SchemaRegistry

SEGMENT_FORMAT = b"event-inbox-segment/1"
SEGMENT_SCHEMA = pa.schema(
    [
        ("batch", pa.int32()),
        ("stream_id", pa.string()),
        ("expected_version", pa.int64()),
        ("event_id", pa.string()),
        ("event_type", pa.string()),
        ("schema_version", pa.int32()),
        ("payload", pa.string()),
        ("actor", pa.string()),
        ("correlation_id", pa.string()),
        ("causation_id", pa.string()),
    ],
    metadata={b"format": SEGMENT_FORMAT},
)

_name_lock = threading.Lock()
_last_ns = 0


def _segment_name() -> str:
    global _last_ns
    with _name_lock:
        now = max(time.time_ns(), _last_ns + 1)
        _last_ns = now
    return f"seg-{now:020d}-{os.getpid()}-{uuid.uuid4().hex[:8]}.parquet"


def write_segment(
    inbox: Path | str,
    batches: Sequence[AppendBatch],
    schemas: SchemaRegistry,
    *,
    default_actor: str = "system",
) -> Path:
    """Validate ``batches`` and publish them as one segment; returns its path.

    Needs no database: any process may call it. The writer ingests the segment's
    batches atomically, checking their expected versions then.
    """
    if not batches:
        raise SegmentError("a segment needs at least one batch")
    prepared = [prepare_batch(b, schemas, default_actor) for b in batches]
    table = prepared_to_table(prepared)
    buffer = io.BytesIO()
    pq.write_table(table, buffer)
    final = Path(inbox) / _segment_name()
    with atomic_writer(final, exclusive=True) as handle:
        handle.write(buffer.getvalue())
    return final


def prepared_to_table(prepared: Sequence[PreparedBatch]) -> pa.Table:
    columns: dict[str, list] = {name: [] for name in SEGMENT_SCHEMA.names}
    for index, batch in enumerate(prepared):
        n = len(batch)
        columns["batch"].extend([index] * max(n, 1))
        columns["stream_id"].extend([batch.stream_id] * max(n, 1))
        columns["expected_version"].extend([batch.expected_version] * max(n, 1))
        if n == 0:  # an empty batch still carries its version check: one null row
            for name in SEGMENT_SCHEMA.names[3:]:
                columns[name].append(None)
            continue
        columns["event_id"].extend(str(uuid.UUID(int=i)) for i in batch.event_ids)
        columns["event_type"].extend(batch.event_types)
        columns["schema_version"].extend(batch.schema_versions)
        columns["payload"].extend(batch.payloads)
        columns["actor"].extend(batch.actors)
        columns["correlation_id"].extend(batch.correlation_ids)
        columns["causation_id"].extend(batch.causation_ids)
    return pa.Table.from_pydict(columns, schema=SEGMENT_SCHEMA)


@dataclasses.dataclass(frozen=True, slots=True)
class Segment:
    """A segment read back: its batches, ready to validate and commit."""

    name: str
    sha256: str
    batches: list[AppendBatch]


def read_segment(path: Path) -> Segment:
    """Parse a segment file; any damage is a ``SegmentError`` naming the file."""
    try:
        data = path.read_bytes()
        table = pq.read_table(io.BytesIO(data))
    except (OSError, pa.ArrowException) as error:
        raise SegmentError(f"{path.name}: not a readable Parquet segment ({error})") from None
    meta = table.schema.metadata or {}
    if meta.get(b"format") != SEGMENT_FORMAT:
        raise SegmentError(f"{path.name}: not an inbox segment (format {meta.get(b'format')!r})")
    if not set(SEGMENT_SCHEMA.names) <= set(table.column_names):
        raise SegmentError(f"{path.name}: missing columns")
    rows = table.select(SEGMENT_SCHEMA.names).to_pylist()
    batches: list[AppendBatch] = []
    current: int | None = None
    head: dict = {}
    events: list[NewEvent] = []
    try:
        for row in rows:
            if row["batch"] != current:
                if current is not None:
                    batches.append(_batch(head, events))
                current, head, events = row["batch"], row, []
            if row["event_id"] is None:
                continue
            events.append(
                NewEvent(
                    event_type=row["event_type"],
                    schema_version=row["schema_version"],
                    payload=orjson.loads(row["payload"]),
                    event_id=uuid.UUID(row["event_id"]),
                    actor=row["actor"],
                    correlation_id=row["correlation_id"],
                    causation_id=row["causation_id"],
                )
            )
        if current is not None:
            batches.append(_batch(head, events))
    except (ValueError, TypeError) as error:
        raise SegmentError(f"{path.name}: malformed row ({error})") from None
    return Segment(path.name, hashlib.sha256(data).hexdigest(), batches)


def _batch(head: dict, events: list) -> AppendBatch:
    return AppendBatch(
        stream_id=head["stream_id"], events=events, expected_version=head["expected_version"]
    )


def pending_segments(inbox: Path) -> list[Path]:
    """Published segments waiting for ingest, oldest first."""
    if not inbox.is_dir():
        return []
    return sorted(p for p in inbox.glob("seg-*.parquet") if p.is_file())
