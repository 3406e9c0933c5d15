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

from store.base import EVENT_COLUMNS, PreparedBatch, prepare_batch
from store.errors import SchemaError, SegmentError, SegmentRejectedError
from store.events import AppendBatch, check_stream_id
from store.fsutil import atomic_writer
from store.schemas import SchemaRegistry

SEGMENT_FORMAT = b"event-inbox-segment/1"
SEGMENT_SCHEMA = pa.schema(
    [
        ("batch", pa.int32()),
        ("stream_id", pa.string()),
        ("expected_version", pa.int64()),
        ("event_id", pa.binary(16)),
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
    import pyarrow.parquet as pq  # 25 ms: for a segment, not for every process that imports us

    prepared = [prepare_batch(b, schemas, default_actor) for b in batches]
    table = prepared_to_table(prepared)
    buffer = io.BytesIO()
    pq.write_table(table, buffer)
    final = Path(inbox) / _segment_name()
    with atomic_writer(final, exclusive=True) as handle:
        handle.write(buffer.getvalue())
    return final


def prepared_to_table(prepared: Sequence[PreparedBatch]) -> pa.Table:
    """Batches as segment rows; an empty batch is one all-null row carrying its check."""
    columns: dict[str, list] = {name: [] for name in SEGMENT_SCHEMA.names if name != "event_id"}
    ids: list[pa.Array] = []
    for index, batch in enumerate(prepared):
        n = len(batch)
        columns["batch"].extend([index] * max(n, 1))
        columns["stream_id"].extend([batch.stream_id] * max(n, 1))
        columns["expected_version"].extend([batch.expected_version] * max(n, 1))
        if n == 0:
            ids.append(pa.nulls(1, pa.binary(16)))
            for name in EVENT_COLUMNS:
                columns[name].append(None)
            continue
        ids.append(
            pa.FixedSizeBinaryArray.from_buffers(
                pa.binary(16), n, [None, pa.py_buffer(batch.event_id_bytes)]
            )
        )
        for name, values in batch.event_columns().items():
            columns[name].extend(values)
    arrays = {
        name: pa.array(values, SEGMENT_SCHEMA.field(name).type) for name, values in columns.items()
    }
    arrays["event_id"] = pa.concat_arrays(ids)
    return pa.table({name: arrays[name] for name in SEGMENT_SCHEMA.names}, schema=SEGMENT_SCHEMA)


@dataclasses.dataclass(frozen=True, slots=True)
class Segment:
    """A segment read back and validated: its batches, ready to commit."""

    name: str
    sha256: str
    batches: list[PreparedBatch]


def read_segment(path: Path, schemas: SchemaRegistry) -> Segment:
    """Parse and validate a segment file; any damage is a ``SegmentError`` naming it.

    The writer validated the events already, but a file is a trust boundary: every
    payload is checked again against its schema before it can be committed.
    """
    import pyarrow.parquet as pq

    try:
        data = path.read_bytes()
        table = pq.read_table(io.BytesIO(data))
    except (OSError, pa.ArrowException) as error:
        raise SegmentError(f"{path.name}: not a readable Parquet segment ({error})") from None
    meta = table.schema.metadata or {}
    if meta.get(b"format") != SEGMENT_FORMAT:
        raise SegmentError(f"{path.name}: not an inbox segment (format {meta.get(b'format')!r})")
    try:
        table = table.select(SEGMENT_SCHEMA.names).cast(SEGMENT_SCHEMA)
    except (KeyError, pa.ArrowException) as error:
        raise SegmentError(f"{path.name}: wrong columns ({error})") from None
    try:
        batches = [
            _prepared(table.slice(start, stop - start), schemas)
            for start, stop in _runs(table.column("batch").to_pylist())
        ]
    except (ValueError, TypeError, orjson.JSONDecodeError) as error:
        raise SegmentError(f"{path.name}: malformed row ({error})") from None
    except SchemaError as error:
        raise SchemaError(f"{path.name}: {error}") from None
    return Segment(path.name, hashlib.sha256(data).hexdigest(), batches)


def _runs(batch_numbers: list[int]) -> list[tuple[int, int]]:
    """``(start, stop)`` row ranges of consecutive equal batch numbers."""
    runs, start = [], 0
    for i in range(1, len(batch_numbers) + 1):
        if i == len(batch_numbers) or batch_numbers[i] != batch_numbers[start]:
            runs.append((start, i))
            start = i
    return runs


def _prepared(rows: pa.Table, schemas: SchemaRegistry) -> PreparedBatch:
    streams = rows.column("stream_id").to_pylist()
    stream_id = check_stream_id(streams[0])
    if len(set(streams)) != 1:
        raise ValueError("one batch names several streams")
    expected = rows.column("expected_version")[0].as_py()
    id_column = rows.column("event_id").combine_chunks()
    if id_column.null_count == len(id_column) == 1:  # an empty batch: only its version check
        return PreparedBatch.empty(stream_id, expected)
    if id_column.null_count:
        raise ValueError("an event without an id")
    start = id_column.offset * 16
    packed = id_column.buffers()[1].to_pybytes()[start : start + 16 * len(id_column)]
    ids = [int.from_bytes(packed[i : i + 16], "big") for i in range(0, len(packed), 16)]
    columns = {name: rows.column(name).to_pylist() for name in EVENT_COLUMNS}
    types, versions, payloads = (
        columns["event_type"],
        columns["schema_version"],
        columns["payload"],
    )
    for kind in set(zip(types, versions, strict=True)):
        is_valid = schemas.is_valid_function(*kind)
        for t, v, payload in zip(types, versions, payloads, strict=True):
            if (t, v) == kind and not is_valid(orjson.loads(payload)):
                schemas.validate(t, v, orjson.loads(payload))  # raises with the reason
    return PreparedBatch(
        stream_id,
        expected,
        ids,
        b"".join(i.to_bytes(16, "big") for i in ids),
        types,
        versions,
        payloads,
        columns["actor"],
        columns["correlation_id"],
        columns["causation_id"],
    )


def pending_segments(inbox: Path) -> list[Path]:
    """Published segments waiting for ingest, oldest first."""
    if not inbox.is_dir():
        return []
    return sorted(p for p in inbox.glob("seg-*.parquet") if p.is_file())


def await_segment(path: Path, timeout_s: float, *, poll_s: float = 0.05) -> bool:
    """Wait for the writer to take the published segment at ``path``: True once it has
    committed it, False while it is still pending after ``timeout_s``.

    Raises:
        SegmentRejectedError: the writer set it aside; the error carries its reason.
    """
    reason = path.parent / "rejected" / f"{path.name}.reason"
    deadline = time.monotonic() + timeout_s
    while True:
        # The writer writes the reason before it moves a segment aside, so a segment that
        # has left the inbox without one was committed.
        if not path.exists():
            if reason.exists():
                raise SegmentRejectedError(path.name, reason.read_text(encoding="utf-8").strip())
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll_s)
