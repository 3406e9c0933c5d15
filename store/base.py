"""The recorder contract and the append algorithm every backend shares.

A backend supplies storage primitives (look up ids and stream heads, insert rows,
read rows) inside its own transaction; the decisions — idempotency, optimistic
concurrency, global positions, timestamps — are made once, here, by ``plan_commit``,
so the memory and DuckDB backends cannot drift apart.

Commits are grouped: appends that arrive while a commit is in flight wait, and the next
one commits all of them in one transaction (one fsync). Each caller's batches are still
planned on their own, in arrival order, so a conflict fails that caller alone
(``plan_group``; docs/architecture.md §2).
"""

from __future__ import annotations

import abc
import dataclasses
import datetime as dt
import threading
import uuid
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np
import orjson
import pyarrow as pa
import pyarrow.compute as pc

from store.errors import ConcurrencyError, DuplicateEventError, SchemaError
from store.events import LOG_SCHEMA, AppendBatch, AppendResult, NewEvent, RecordedEvent
from store.schemas import SchemaRegistry

UTC = dt.UTC


_JSON_OPTIONS = orjson.OPT_SORT_KEYS | orjson.OPT_SERIALIZE_NUMPY


def encode_payload(payload: Any) -> str:
    """Canonical JSON text of a payload: sorted keys, no spaces, numpy allowed."""
    try:
        return orjson.dumps(payload, option=_JSON_OPTIONS).decode()
    except TypeError as error:
        raise SchemaError(f"payload is not JSON-serialisable: {error}") from error


EVENT_COLUMNS = (
    "event_type",
    "schema_version",
    "payload",
    "actor",
    "correlation_id",
    "causation_id",
)
"""Log columns that come one per event from the writer, besides the event id."""


@dataclasses.dataclass(frozen=True, slots=True)
class PreparedBatch:
    """A validated batch in columns, ready for ``plan_commit``."""

    stream_id: str
    expected_version: int | None
    event_ids: list[int]
    """``uuid.UUID.int`` of each event id (ints hash and pack far faster than UUIDs)."""
    event_id_bytes: bytes
    """The ids packed as 16 big-endian bytes each, for Arrow."""
    event_types: list[str]
    schema_versions: list[int]
    payloads: list[str]
    actors: list[str]
    correlation_ids: list[str | None]
    causation_ids: list[str | None]

    def __len__(self) -> int:
        return len(self.event_ids)

    def event_columns(self) -> dict[str, list[Any]]:
        """The per-event columns other than ids, by their log column names."""
        return dict(
            zip(
                EVENT_COLUMNS,
                (
                    self.event_types,
                    self.schema_versions,
                    self.payloads,
                    self.actors,
                    self.correlation_ids,
                    self.causation_ids,
                ),
                strict=True,
            )
        )

    @classmethod
    def empty(cls, stream_id: str, expected_version: int | None) -> PreparedBatch:
        """A batch with no events: it only checks the stream's version."""
        return cls(stream_id, expected_version, [], b"", [], [], [], [], [], [])


@dataclasses.dataclass(frozen=True, slots=True)
class StoredRef:
    """What the log already holds under an event id (for the idempotency check)."""

    stream_id: str
    stream_version: int
    global_position: int
    event_type: str
    schema_version: int
    payload: str


@dataclasses.dataclass(frozen=True, slots=True)
class RowChunk:
    """One batch's new rows: positions and versions count up from the given starts."""

    batch: PreparedBatch
    first_position: int
    first_version: int

    def stored(self) -> Iterator[tuple[int, StoredRef]]:
        """``(event id, what the log holds under it)`` for each row, once committed."""
        b = self.batch
        for i, event_id in enumerate(b.event_ids):
            yield event_id, StoredRef(b.stream_id, self.first_version + i,
                                      self.first_position + i, b.event_types[i],
                                      b.schema_versions[i], b.payloads[i])


@dataclasses.dataclass(slots=True)
class CommitPlan:
    """Rows to insert and the new heads, decided before anything is written."""

    chunks: list[RowChunk]
    results: list[AppendResult]
    stream_heads: dict[str, tuple[int, int]]
    """``{stream_id: (version, last_position)}`` for streams that grew."""
    head_position: int
    recorded_at: dt.datetime
    known_streams: frozenset[str] = frozenset()
    """Streams that had events before this commit (the others are new)."""

    def rows(self) -> list[tuple[Any, ...]]:
        """The new rows as tuples in ``LOG_SCHEMA``'s column order (event ids as text)."""
        out = []
        for chunk in self.chunks:
            b = chunk.batch
            for i, event_id in enumerate(b.event_ids):
                out.append((chunk.first_position + i, str(uuid.UUID(int=event_id)),
                            b.stream_id, chunk.first_version + i, b.event_types[i],
                            b.schema_versions[i], b.payloads[i], b.actors[i], self.recorded_at,
                            b.correlation_ids[i], b.causation_ids[i]))
        return out

    def to_arrow(self, *, uuid_ids: bool = False) -> pa.Table:
        """The new rows as ``LOG_SCHEMA`` (event ids as text, or as Arrow UUIDs)."""
        n = sum(len(chunk.batch) for chunk in self.chunks)
        positions = np.empty(n, np.int64)
        versions = np.empty(n, np.int64)
        streams: list[str] = []
        ids: list[int] = []
        id_bytes: list[bytes] = []
        columns: dict[str, list[Any]] = {name: [] for name in EVENT_COLUMNS}
        offset = 0
        for chunk in self.chunks:
            batch = chunk.batch
            k = len(batch)
            positions[offset : offset + k] = np.arange(k) + chunk.first_position
            versions[offset : offset + k] = np.arange(k) + chunk.first_version
            offset += k
            streams.extend([batch.stream_id] * k)
            ids.extend(batch.event_ids)
            id_bytes.append(batch.event_id_bytes)
            for name, values in batch.event_columns().items():
                columns[name].extend(values)
        micros = (self.recorded_at - _EPOCH) // dt.timedelta(microseconds=1)
        arrays = {
            name: pa.array(columns[name], LOG_SCHEMA.field(name).type) for name in EVENT_COLUMNS
        }
        arrays.update(
            global_position=_int64_array(positions, pa.int64()),
            event_id=packed_uuid_array(b"".join(id_bytes))
            if uuid_ids
            else pa.array([str(uuid.UUID(int=i)) for i in ids], pa.string()),
            stream_id=pa.array(streams, pa.string()),
            stream_version=_int64_array(versions, pa.int64()),
            recorded_at=_int64_array(np.full(n, micros, np.int64),
                                     LOG_SCHEMA.field("recorded_at").type),
        )
        return pa.table({name: arrays[name] for name in LOG_SCHEMA.names})


_EPOCH = dt.datetime(1970, 1, 1, tzinfo=UTC)


def _int64_array(values: np.ndarray, kind: pa.DataType) -> pa.Array:
    """An Arrow array of a 64-bit type over ``values``' buffer. ``pa.array`` of a NumPy
    array would import ``numpy.ma`` (25 ms, a tenth of a CLI edit) to look for masks."""
    return pa.Array.from_buffers(kind, len(values), [None, pa.py_buffer(values)])


def packed_uuid_array(packed: bytes) -> pa.Array:
    """Arrow ``uuid`` array from ids packed as 16 big-endian bytes each."""
    storage = pa.FixedSizeBinaryArray.from_buffers(
        pa.binary(16), len(packed) // 16, [None, pa.py_buffer(packed)]
    )
    return pa.ExtensionArray.from_storage(pa.uuid(), storage)


def prepare_batch(batch: AppendBatch, schemas: SchemaRegistry, default_actor: str) -> PreparedBatch:
    """Validate every payload and encode it; raises before anything is written."""
    if not batch.events:
        return PreparedBatch.empty(batch.stream_id, batch.expected_version)
    # One comprehension per field keeps the per-event work small; this is the hot path.
    events = batch.events
    ids = [e.event_id for e in events]
    types = [e.event_type for e in events]
    versions = [e.schema_version for e in events]
    raw_payloads = [e.payload for e in events]
    actors = [e.actor or default_actor for e in events]
    correlations = [e.correlation_id for e in events]
    causations = [e.causation_id for e in events]
    try:
        if len(set(types)) == 1 and len(set(versions)) == 1:
            payloads = _encode_all(schemas, types[0], versions[0], raw_payloads)
        else:
            keys = list(zip(types, versions, strict=True))
            payloads = [""] * len(keys)
            for kind in set(keys):
                rows = [i for i, key in enumerate(keys) if key == kind]
                texts = _encode_all(schemas, *kind, [raw_payloads[i] for i in rows])
                for i, text in zip(rows, texts, strict=True):
                    payloads[i] = text
    except (SchemaError, TypeError) as error:
        index = _first_bad(batch, schemas)
        if isinstance(error, TypeError):
            error = SchemaError(f"payload is not JSON-serialisable: {error}")
        raise SchemaError(f"{batch.stream_id} event {index}: {error}") from None
    event_ints = [event_id.int for event_id in ids]
    return PreparedBatch(
        batch.stream_id,
        batch.expected_version,
        event_ints,
        b"".join([i.to_bytes(16, "big") for i in event_ints]),
        types,
        versions,
        payloads,
        actors,
        correlations,
        causations,
    )


def _encode_all(
    schemas: SchemaRegistry, event_type: str, version: int, payloads: Sequence[Any]
) -> list[str]:
    """Validate and encode payloads of one type and version."""
    dumps = orjson.dumps
    try:
        all_valid = all(map(schemas.is_valid_function(event_type, version), payloads))
    except ValueError:  # numpy values: take the careful path below
        all_valid = False
    if not all_valid:
        check = schemas.validator(event_type, version)
        payloads = [check(p) for p in payloads]
    return [dumps(p, option=_JSON_OPTIONS).decode() for p in payloads]


def _first_bad(batch: AppendBatch, schemas: SchemaRegistry) -> int:
    """Index of the first event that fails, for the error message (slow path only)."""
    for i, event in enumerate(batch.events):
        try:
            encode_payload(schemas.validate(event.event_type, event.schema_version, event.payload))
        except SchemaError:
            return i
    return -1


def plan_commit(
    batches: Sequence[PreparedBatch],
    *,
    existing: dict[int, StoredRef],
    stream_versions: dict[str, int],
    head_position: int,
    last_recorded_at: dt.datetime | None,
    now: dt.datetime,
) -> CommitPlan:
    """Decide one commit: which batches are retries, check versions, assign positions.

    Args:
        batches: the commit's batches, applied in order.
        existing: stored events among the batches' ids (keyed by ``UUID.int``).
        stream_versions: current version of every stream the batches name (absent = 0).
        head_position: the log's last global position (0 when empty).
        last_recorded_at: the last event's timestamp, or None.
        now: the clock; the commit's timestamp never goes below ``last_recorded_at``.

    Raises:
        ConcurrencyError: a stream is not at its batch's expected version.
        DuplicateEventError: an id repeats within the commit, a retry is partial,
            or a stored id is reused for a different event.
    """
    all_ids = [event_id for batch in batches for event_id in batch.event_ids]
    if len(set(all_ids)) != len(all_ids):
        seen: set[int] = set()
        twice = next(i for i in all_ids if i in seen or seen.add(i))  # type: ignore[func-returns-value]
        raise DuplicateEventError(f"event_id {uuid.UUID(int=twice)} appears twice in one append")

    recorded_at = now if last_recorded_at is None or now > last_recorded_at else last_recorded_at
    versions = dict(stream_versions)
    position = head_position
    chunks: list[RowChunk] = []
    results: list[AppendResult] = []
    heads: dict[str, tuple[int, int]] = {}
    for batch in batches:
        stream = batch.stream_id
        hits = [existing.get(event_id) for event_id in batch.event_ids] if existing else []
        n_hits = sum(hit is not None for hit in hits)
        if n_hits and n_hits == len(batch):
            results.append(_retried(batch, hits))  # type: ignore[arg-type]
            continue
        if n_hits:
            first = next(i for i, hit in enumerate(hits) if hit is not None)
            raise DuplicateEventError(
                f"event_id {uuid.UUID(int=batch.event_ids[first])} is already stored but the "
                "rest of its batch is not; a retry must repeat the whole batch"
            )
        current = versions.get(stream, 0)
        if batch.expected_version is not None and batch.expected_version != current:
            raise ConcurrencyError(stream, batch.expected_version, current)
        n = len(batch)
        if n == 0:
            results.append(
                AppendResult(
                    stream_id=stream,
                    stream_version=current,
                    first_position=0,
                    last_position=0,
                    n_events=0,
                )
            )
            continue
        chunks.append(RowChunk(batch, position + 1, current + 1))
        results.append(
            AppendResult(
                stream_id=stream,
                stream_version=current + n,
                first_position=position + 1,
                last_position=position + n,
                n_events=n,
            )
        )
        position += n
        versions[stream] = current + n
        heads[stream] = (current + n, position)
    return CommitPlan(chunks, results, heads, position, recorded_at)


def _retried(batch: PreparedBatch, hits: list[StoredRef]) -> AppendResult:
    for i, hit in enumerate(hits):
        same = (
            hit.stream_id == batch.stream_id
            and hit.event_type == batch.event_types[i]
            and hit.schema_version == batch.schema_versions[i]
            and orjson.loads(hit.payload) == orjson.loads(batch.payloads[i])
        )
        if not same:
            raise DuplicateEventError(
                f"event_id {uuid.UUID(int=batch.event_ids[i])} is already stored as a different "
                f"event ({hit.event_type} on {hit.stream_id}); event ids must be unique"
            )
    positions = [hit.global_position for hit in hits]
    return AppendResult(
        stream_id=batch.stream_id,
        stream_version=max(hit.stream_version for hit in hits),
        first_position=min(positions),
        last_position=max(positions),
        n_events=len(hits),
        duplicate=True,
    )


@dataclasses.dataclass(eq=False, slots=True)
class CommitRequest:
    """One caller's batches (atomic together) waiting for a commit, then its outcome."""

    batches: Sequence[PreparedBatch]
    hook: Callable[[Any, list[AppendResult]], None] | None = None
    """Runs in the commit's transaction with this request's results (the inbox's
    bookkeeping); not run when the request fails."""
    results: list[AppendResult] | None = None
    error: BaseException | None = None
    done: bool = False

    def finish(self, outcome: list[AppendResult] | BaseException) -> None:
        if isinstance(outcome, BaseException):
            self.error = outcome
        else:
            self.results = outcome
        self.done = True


def plan_group(
    requests: Sequence[CommitRequest],
    *,
    existing: dict[int, StoredRef],
    stream_versions: dict[str, int],
    head_position: int,
    last_recorded_at: dt.datetime | None,
    now: dt.datetime,
) -> tuple[CommitPlan, list[list[AppendResult] | Exception]]:
    """Plan one transaction for several callers: each request is planned by
    ``plan_commit`` against the state the requests before it leave, in order, so positions
    stay contiguous in arrival order; a request that conflicts (or repeats ids wrongly)
    gets its error and leaves the state as it was. A request repeating an earlier one of
    the same group is a retry, as if that one were stored.

    Returns the combined plan (the rows of every request that succeeded) and each
    request's results or error.
    """
    # Only a group where a later caller repeats an earlier one's ids needs the earlier rows
    # as if stored; building them for every event would cost half an append's time.
    ids = [i for request in requests for batch in request.batches for i in batch.event_ids]
    repeats = len(requests) > 1 and len(set(ids)) != len(ids)
    known = dict(existing) if repeats else existing
    versions = dict(stream_versions)
    position = head_position
    recorded_at = now if last_recorded_at is None or now > last_recorded_at else last_recorded_at
    chunks: list[RowChunk] = []
    heads: dict[str, tuple[int, int]] = {}
    outcomes: list[list[AppendResult] | Exception] = []
    for request in requests:
        try:
            plan = plan_commit(request.batches, existing=known, stream_versions=versions,
                               head_position=position, last_recorded_at=recorded_at,
                               now=recorded_at)
        except (ConcurrencyError, DuplicateEventError) as error:
            outcomes.append(error)
            continue
        outcomes.append(plan.results)
        for chunk in plan.chunks if repeats else ():
            known.update(chunk.stored())
        chunks.extend(plan.chunks)
        heads.update(plan.stream_heads)
        versions.update({stream: version for stream, (version, _) in plan.stream_heads.items()})
        position = plan.head_position
    existed = frozenset(stream for stream, version in stream_versions.items() if version > 0)
    return CommitPlan(chunks, [], heads, position, recorded_at, existed), outcomes


class OwnedLock:
    """A reentrant lock that knows whether the calling thread holds it."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._owner: int | None = None
        self._depth = 0

    def acquire(self, blocking: bool = True, timeout: float = -1) -> bool:
        if not self._lock.acquire(blocking, timeout):
            return False
        self._owner = threading.get_ident()
        self._depth += 1
        return True

    def release(self) -> None:
        self._depth -= 1
        if not self._depth:
            self._owner = None
        self._lock.release()

    def held(self) -> bool:
        """Whether this thread holds the lock."""
        return self._owner == threading.get_ident()

    def __enter__(self) -> OwnedLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


@dataclasses.dataclass(frozen=True, kw_only=True, slots=True)
class ReadFilter:
    """Which slice of the log to read."""

    stream_id: str | None = None
    after: int = 0
    """Exclusive lower bound on global_position."""
    until: int | None = None
    """Inclusive upper bound on global_position ("as of" a position)."""
    until_time: dt.datetime | None = None
    """Inclusive upper bound on recorded_at ("as of" a time)."""
    event_types: tuple[str, ...] | None = None
    limit: int | None = None

    def __post_init__(self) -> None:
        if self.until_time is not None and self.until_time.tzinfo is None:
            raise ValueError("until_time must be timezone-aware (UTC)")
        if self.event_types is not None:
            object.__setattr__(self, "event_types", tuple(self.event_types))


class Recorder(abc.ABC):
    """An append-only event log with the guarantees of docs/architecture.md §2."""

    def __init__(self, schemas: SchemaRegistry, *, default_actor: str = "system") -> None:
        self.schemas = schemas
        self.default_actor = default_actor
        self._write_lock = OwnedLock()
        self._queue: list[CommitRequest] = []
        self._queue_lock = threading.Lock()
        self._test_pause_before_commit: Callable[[], None] | None = None
        """Test seam: called inside the transaction, after positions are assigned."""
        self.commit_counts = [0, 0]
        """``[transactions, requests]`` committed so far: their ratio is the mean group
        size (benchmarks report it)."""

    @property
    def write_lock(self) -> OwnedLock:
        """Held for every write of this process; hold it to make check-then-commit atomic
        (a commit made while holding it is committed alone, so no other caller's events
        come between the check and it)."""
        return self._write_lock

    # -- writing ---------------------------------------------------------------
    def append(
        self,
        stream_id: str,
        events: Sequence[NewEvent],
        *,
        expected_version: int | None = None,
    ) -> AppendResult:
        """Append ``events`` to one stream atomically.

        Raises:
            ConcurrencyError: ``expected_version`` given and the stream is elsewhere.
            SchemaError: a payload fails its schema. Nothing is written in either case.
        """
        batch = AppendBatch(stream_id=stream_id, events=events, expected_version=expected_version)
        return self.append_batches([batch])[0]

    def append_batches(self, batches: Sequence[AppendBatch]) -> list[AppendResult]:
        """Append several batches (any streams) in one transaction: all or nothing."""
        prepared = [prepare_batch(b, self.schemas, self.default_actor) for b in batches]
        return self.commit(prepared)

    def commit(
        self,
        batches: Sequence[PreparedBatch],
        *,
        hook: Callable[[Any, list[AppendResult]], None] | None = None,
    ) -> list[AppendResult]:
        """Commit prepared batches atomically (see ``plan_commit`` for the rules), in one
        transaction with the other callers' that arrive while a commit is in flight.

        ``hook(transaction, results)`` runs in the transaction before it commits.
        """
        request = CommitRequest(list(batches), hook)
        if self._write_lock.held():
            # Inside a check-then-commit section: this commit alone, now.
            self._commit_group([request])
        else:
            with self._queue_lock:
                self._queue.append(request)
            while not request.done:
                with self._write_lock:
                    if request.done:
                        break
                    with self._queue_lock:
                        group, self._queue = self._queue, []
                    self._commit_group(group)
        if request.error is not None:
            raise request.error
        assert request.results is not None
        return request.results

    def waiting(self) -> int:
        """How many appends wait for the commit in flight (they share the next one)."""
        with self._queue_lock:
            return len(self._queue)

    def _commit_group(self, group: list[CommitRequest]) -> None:
        """Commit ``group`` in one transaction; if it fails as a whole (a hook or the
        database raising), commit each request alone, so only the one at fault fails."""
        try:
            self._commit_requests(group)
            self.commit_counts[0] += 1
            self.commit_counts[1] += len(group)
        except BaseException as error:
            if len(group) == 1 or not isinstance(error, Exception):
                for request in group:
                    if not request.done:
                        request.finish(error)
                if not isinstance(error, Exception):
                    raise
                return
            for request in group:
                try:
                    self._commit_requests([request])
                except Exception as alone:  # noqa: BLE001 - the caller gets it
                    request.finish(alone)

    @abc.abstractmethod
    def _commit_requests(self, group: list[CommitRequest]) -> None:
        """Plan (``plan_group``) and write ``group`` in one transaction, then ``finish``
        each request; raise, finishing none, when the transaction fails."""

    # -- reading ---------------------------------------------------------------
    @abc.abstractmethod
    def stream_version(self, stream_id: str) -> int:
        """Current version of a stream; 0 when it has no events."""

    @abc.abstractmethod
    def head_position(self) -> int:
        """The last committed global position; 0 for an empty log."""

    @abc.abstractmethod
    def position_at(self, time: dt.datetime) -> int:
        """The last global position recorded at or before ``time`` (0 if none)."""

    @abc.abstractmethod
    def read_raw(self, where: ReadFilter) -> pa.Table:
        """The stored rows (``LOG_SCHEMA``), in global order, as written."""

    def read_arrow(self, *, upcast: bool = True, **where: Any) -> pa.Table:
        """Rows of the log in global order; payloads upcast to the latest versions.

        Keyword arguments are the fields of ``ReadFilter``.
        """
        table = self.read_raw(ReadFilter(**where))
        return upcast_table(table, self.schemas) if upcast else table

    def read(self, *, upcast: bool = True, **where: Any) -> list[RecordedEvent]:
        """Events of the log in global order (see ``read_arrow``)."""
        return table_to_events(self.read_arrow(upcast=upcast, **where))

    def close(self) -> None:  # noqa: B027 - optional for backends holding nothing
        """Release what the backend holds."""


def upcast_table(table: pa.Table, schemas: SchemaRegistry) -> pa.Table:
    """Return ``table`` with every known payload at its latest schema version.

    Unknown event types pass through unchanged; a version newer than the registry
    knows raises ``SchemaError``.
    """
    if table.num_rows == 0:
        return table
    types = table.column("event_type")
    versions = table.column("schema_version")
    stale = None
    for event_type in pc.unique(types).to_pylist():
        if event_type not in schemas.event_types:
            continue
        latest = schemas.latest(event_type)
        is_type = pc.equal(types, event_type)
        newer = pc.and_(is_type, pc.greater(versions, latest))
        if pc.any(newer).as_py():
            index = pc.index(newer, True).as_py()
            raise SchemaError(
                f"event at position {table.column('global_position')[index].as_py()} is "
                f"{event_type} v{versions[index].as_py()}, newer than this program knows "
                f"(up to v{latest}); upgrade it"
            )
        older = pc.and_(is_type, pc.less(versions, latest))
        stale = older if stale is None else pc.or_(stale, older)
    if stale is None or not pc.any(stale).as_py():
        return table
    rows = pc.indices_nonzero(stale).to_pylist()
    payloads = table.column("payload").to_pylist()
    new_versions = versions.to_pylist()
    type_list = types.to_pylist()
    for i in rows:
        version, payload = schemas.upcast(type_list[i], new_versions[i], orjson.loads(payloads[i]))
        new_versions[i] = version
        payloads[i] = encode_payload(payload)
    table = table.set_column(
        table.schema.get_field_index("payload"), "payload", pa.array(payloads, pa.string())
    )
    return table.set_column(
        table.schema.get_field_index("schema_version"),
        "schema_version",
        pa.array(new_versions, pa.int32()),
    )


def table_to_events(table: pa.Table) -> list[RecordedEvent]:
    """Rows of ``LOG_SCHEMA`` as ``RecordedEvent`` objects."""
    out = []
    for row in table.to_pylist():
        row["event_id"] = uuid.UUID(row["event_id"])
        row["payload"] = orjson.loads(row["payload"])
        out.append(RecordedEvent(**row))
    return out
