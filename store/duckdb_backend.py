"""The DuckDB recorder: one read-write process owns ``events.duckdb``.

How each guarantee is kept (docs/architecture.md §2):

- append-only: statement triggers on ``events`` abort any UPDATE, DELETE or TRUNCATE;
- idempotency and optimistic concurrency: decided by ``plan_commit`` inside the
  transaction, from the stored ids and the ``streams`` heads;
- one total order: every commit reads and rewrites the single row of
  ``meta.log_head``, so two transactions that both assign positions conflict in the
  database itself, and this process serialises its own commits with a lock; positions
  are therefore assigned in commit order and a reader can never skip one;
- durability: DuckDB fsyncs its write-ahead log at every commit; appends that arrive
  while a commit is in flight share the next one (``Recorder.commit``).

The log table carries no index: a unique index on random UUIDs would double the cost
of an append (BENCHMARKS.md), and the checks above already cover what it would catch.
"""

from __future__ import annotations

import abc
import contextlib
import datetime as dt
import os
import re
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import duckdb
import pyarrow as pa

from store import failpoints
from store.base import (
    UTC,
    CommitPlan,
    CommitRequest,
    PreparedBatch,
    ReadFilter,
    Recorder,
    StoredRef,
    packed_uuid_array,
    plan_group,
)
from store.errors import (
    AlreadyOpenError,
    StoreError,
    StoreFormatError,
    StoreLockedError,
)
from store.events import LOG_SCHEMA, AppendResult
from store.idfilter import BUILD_FROM, KnownIds
from store.schemas import SchemaRegistry

MIGRATIONS: tuple[tuple[str, str], ...] = (
    (
        "0001_log",
        """
        CREATE TABLE events (
            global_position BIGINT NOT NULL,
            event_id UUID NOT NULL,
            stream_id VARCHAR NOT NULL,
            stream_version BIGINT NOT NULL,
            event_type VARCHAR NOT NULL,
            schema_version INTEGER NOT NULL,
            payload JSON NOT NULL,
            actor VARCHAR NOT NULL,
            recorded_at TIMESTAMPTZ NOT NULL,
            correlation_id VARCHAR,
            causation_id VARCHAR
        );
        CREATE TABLE streams (
            stream_id VARCHAR PRIMARY KEY,
            version BIGINT NOT NULL,
            last_position BIGINT NOT NULL
        );
        CREATE TABLE meta.log_head (
            id INTEGER PRIMARY KEY,
            position BIGINT NOT NULL,
            recorded_at TIMESTAMPTZ
        );
        INSERT INTO meta.log_head VALUES (1, 0, NULL);
        CREATE TABLE meta.immutable_sink (x INTEGER);
        CREATE TRIGGER events_no_update AFTER UPDATE ON events FOR EACH STATEMENT
            INSERT INTO meta.immutable_sink
            SELECT error('events are immutable: the log is append-only');
        CREATE TRIGGER events_no_delete AFTER DELETE ON events FOR EACH STATEMENT
            INSERT INTO meta.immutable_sink
            SELECT error('events are immutable: the log is append-only');
        """,
    ),
    (
        "0002_inbox",
        """
        CREATE TABLE meta.ingested_segments (
            name VARCHAR PRIMARY KEY,
            sha256 VARCHAR NOT NULL,
            n_events BIGINT NOT NULL,
            first_position BIGINT NOT NULL,
            last_position BIGINT NOT NULL,
            ingested_at TIMESTAMPTZ NOT NULL
        );
        CREATE TABLE meta.rejected_segments (
            name VARCHAR NOT NULL,
            reason VARCHAR NOT NULL,
            rejected_at TIMESTAMPTZ NOT NULL
        );
        """,
    ),
    (
        "0003_projections",
        """
        CREATE TABLE meta.projections (
            name VARCHAR PRIMARY KEY,
            version INTEGER NOT NULL,
            position BIGINT NOT NULL,
            updated_at TIMESTAMPTZ NOT NULL
        );
        """,
    ),
)

_LOCK_PID_RE = re.compile(r"PID (\d+)")
_SMALL = 256
"""Up to this many ids, look them up through a parameter rather than an Arrow table."""
_STORED_COLUMNS = ("event_id, stream_id, stream_version, global_position, event_type, "
                   "schema_version, payload::VARCHAR")
"""What the idempotency check reads of a stored event (`StoredRef` after the id)."""
_open_writers: set[str] = set()
_open_writers_lock = threading.Lock()

_READ_COLUMNS = (
    "global_position, event_id::VARCHAR AS event_id, stream_id, stream_version, event_type, "
    "schema_version, payload::VARCHAR AS payload, actor, recorded_at, correlation_id, causation_id"
)


def connect(path: Path, *, read_only: bool, wait_s: float = 0.0) -> duckdb.DuckDBPyConnection:
    """Open ``path``; a lock held elsewhere becomes ``StoreLockedError`` after ``wait_s``."""
    deadline = time.monotonic() + wait_s
    delay = 0.02
    while True:
        try:
            con = duckdb.connect(str(path), read_only=read_only)
            break
        except duckdb.IOException as error:
            message = str(error)
            if "lock" not in message.lower():
                raise StoreFormatError(f"cannot open {path}: {message}") from error
            if time.monotonic() >= deadline:
                match = _LOCK_PID_RE.search(message)
                raise StoreLockedError(str(path), int(match.group(1)) if match else None) from None
            time.sleep(delay)
            delay = min(delay * 2, 0.25)
        except duckdb.ConnectionException as error:
            # Same process, other configuration (read-only beside read-write).
            raise StoreError(f"{path} is already open in this process: {error}") from error
        except duckdb.Error as error:
            raise StoreFormatError(f"cannot open {path}: {error}") from error
    # Timestamps come back in UTC whatever the machine's zone.
    con.execute("SET GLOBAL TimeZone = 'UTC'")
    return con


def migrate(con: duckdb.DuckDBPyConnection) -> list[str]:
    """Apply the named migrations this store lacks, each in its own transaction."""
    con.execute("CREATE SCHEMA IF NOT EXISTS meta")
    con.execute(
        "CREATE TABLE IF NOT EXISTS meta.migrations "
        "(name VARCHAR PRIMARY KEY, applied_at TIMESTAMPTZ NOT NULL)"
    )
    applied = {row[0] for row in con.execute("SELECT name FROM meta.migrations").fetchall()}
    check_known_migrations(applied)
    done = []
    for name, sql in MIGRATIONS:
        if name in applied:
            continue
        con.execute("BEGIN TRANSACTION")
        try:
            con.execute(sql)
            con.execute("INSERT INTO meta.migrations VALUES (?, ?)", [name, dt.datetime.now(UTC)])
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise
        done.append(name)
    return done


def check_known_migrations(applied: set[str]) -> None:
    known = {name for name, _ in MIGRATIONS}
    future = sorted(applied - known)
    if future:
        raise StoreFormatError(
            f"store was written by a newer program (unknown migrations: {', '.join(future)}); "
            "upgrade WildLIFT"
        )


def read_sql(where: ReadFilter, table: str = "events") -> tuple[str, list[Any]]:
    """SQL and parameters selecting ``where`` from a table or view shaped like the log."""
    clauses = ["global_position > ?"]
    params: list[Any] = [where.after]
    if where.until is not None:
        clauses.append("global_position <= ?")
        params.append(where.until)
    if where.until_time is not None:
        clauses.append("recorded_at <= ?")
        params.append(where.until_time)
    if where.stream_id is not None:
        clauses.append("stream_id = ?")
        params.append(where.stream_id)
    if where.event_types is not None:
        clauses.append("list_contains(?, event_type)")
        params.append(list(where.event_types))
    conditions = " AND ".join(clauses)
    sql = f"SELECT {_READ_COLUMNS} FROM {table} WHERE {conditions} ORDER BY global_position"
    if where.limit is not None:
        sql += f" LIMIT {int(where.limit)}"
    return sql, params


def fetch_log(con: duckdb.DuckDBPyConnection, sql: str, params: list[Any]) -> pa.Table:
    table = con.sql(sql, params=params).to_arrow_table()
    return table.cast(LOG_SCHEMA)


class SqlRecorder(Recorder):
    """A recorder whose log is the SQL table ``events``: the database, or its snapshot."""

    def __init__(self, schemas: SchemaRegistry, *, default_actor: str = "system") -> None:
        super().__init__(schemas, default_actor=default_actor)
        self._pinned = threading.local()
        """The thread's cursor inside `read_transaction`."""

    @abc.abstractmethod
    def cursor(self) -> duckdb.DuckDBPyConnection:
        """A connection of its own for reading from any thread; close it after use."""

    @contextlib.contextmanager
    def reading(self) -> Iterator[duckdb.DuckDBPyConnection]:
        """A cursor for the block, closed after it (inside `read_transaction`, that one's)."""
        pinned = getattr(self._pinned, "cursor", None)
        if pinned is not None:
            yield pinned
            return
        cur = self.cursor()
        try:
            yield cur
        finally:
            cur.close()

    @contextlib.contextmanager
    def read_transaction(self) -> Iterator[None]:
        """Every read of this thread inside the block sees one committed state, while other
        threads go on committing (a DuckDB transaction is a snapshot). Nested blocks share
        the outer one."""
        if getattr(self._pinned, "cursor", None) is not None:
            yield
            return
        cur = self.cursor()
        try:
            # The snapshot is taken at the transaction's first read, which every read in
            # the block then shares.
            cur.execute("BEGIN TRANSACTION")
            self._pinned.cursor = cur
            yield
        finally:
            self._pinned.cursor = None
            with contextlib.suppress(duckdb.Error):
                cur.execute("ROLLBACK")
            cur.close()

    def stream_version(self, stream_id: str) -> int:
        with self.reading() as cur:
            rows = cur.execute(
                "SELECT version FROM streams WHERE stream_id = ?", [stream_id]
            ).fetchall()
        return rows[0][0] if rows else 0

    def position_at(self, time: dt.datetime) -> int:
        with self.reading() as cur:
            return cur.execute(
                "SELECT coalesce(max(global_position), 0) FROM events WHERE recorded_at <= ?",
                [time],
            ).fetchall()[0][0]

    def read_raw(self, where: ReadFilter) -> pa.Table:
        sql, params = read_sql(where)
        with self.reading() as cur:
            return fetch_log(cur, sql, params)


class DuckDBRecorder(SqlRecorder):
    """The log in a DuckDB file, opened by one writer process (or read-only)."""

    def __init__(
        self,
        path: Path | str,
        schemas: SchemaRegistry,
        *,
        read_only: bool = False,
        default_actor: str = "system",
        wait_s: float = 0.0,
    ) -> None:
        super().__init__(schemas, default_actor=default_actor)
        self.path = Path(path)
        self.read_only = read_only
        self._key = os.path.realpath(self.path)
        if not read_only:
            with _open_writers_lock:
                if self._key in _open_writers:
                    raise AlreadyOpenError(
                        f"{self.path} is already open for writing in this process; reuse that store"
                    )
                _open_writers.add(self._key)
        try:
            self._con = connect(self.path, read_only=read_only, wait_s=wait_s)
            if read_only:
                self._check_read_only_format()
            else:
                migrate(self._con)
            self._cursor_root = self._con.cursor()
            self._cursor_lock = threading.Lock()
            self._known: KnownIds | None = None
            """The log's ids, once it is long enough to be worth holding (`KnownIds`)."""
            self.on_write: Callable[[duckdb.DuckDBPyConnection, CommitPlan], None] | None = None
            """Runs in every commit's transaction after its rows are written (the store's
            projections); raising aborts the commit."""
        except BaseException:
            self._release()
            raise
        self._closed = False

    def _check_read_only_format(self) -> None:
        try:
            applied = {
                r[0] for r in self._con.execute("SELECT name FROM meta.migrations").fetchall()
            }
        except duckdb.CatalogException:
            raise StoreFormatError(f"{self.path} is not an event-store database") from None
        check_known_migrations(applied)
        missing = [name for name, _ in MIGRATIONS if name not in applied]
        if missing:
            raise StoreFormatError(
                f"{self.path} needs migrations {missing}; open it once for writing"
            )

    def _release(self) -> None:
        if not self.read_only:
            with _open_writers_lock:
                _open_writers.discard(self._key)

    @contextlib.contextmanager
    def transaction(self) -> Iterator[duckdb.DuckDBPyConnection]:
        """A write transaction on the writer's connection (serialised in this process)."""
        if self.read_only:
            raise StoreError(f"{self.path} is open read-only")
        with self._write_lock:
            con = self._con
            con.execute("BEGIN TRANSACTION")
            try:
                yield con
            except BaseException:
                with contextlib.suppress(duckdb.Error):
                    con.execute("ROLLBACK")
                raise
            try:
                con.execute("COMMIT")
            except (duckdb.TransactionException, duckdb.IOException) as error:
                with contextlib.suppress(duckdb.Error):
                    con.execute("ROLLBACK")
                if _is_write_failure(error):
                    raise StoreError(
                        f"{self.path}: cannot write ({_first_line(error)}); nothing was "
                        "committed: free disk space and retry"
                    ) from error
                raise StoreError(
                    f"another writer committed concurrently ({error}); retry"
                ) from error

    def cursor(self) -> duckdb.DuckDBPyConnection:
        # Cursors come from a connection that never runs statements, so a reader never
        # waits for a commit in flight on the writer's connection.
        with self._cursor_lock:
            return self._cursor_root.cursor()

    def _commit_requests(self, group: list[CommitRequest]) -> None:
        with self.transaction() as con:
            plan, outcomes = self._plan(con, group)
            self._write(con, plan)
            for request, outcome in zip(group, outcomes, strict=True):
                if request.hook is not None and not isinstance(outcome, Exception):
                    request.hook(con, outcome)
            if self.on_write is not None and plan.chunks:
                self.on_write(con, plan)
            if self._known is not None:  # before the commit: a superset is harmless
                self._known.add(i for chunk in plan.chunks for i in chunk.batch.event_ids)
            if self._test_pause_before_commit is not None:
                self._test_pause_before_commit()
            failpoints.hit("append.before-commit")
        failpoints.hit("append.after-commit")
        for request, outcome in zip(group, outcomes, strict=True):
            request.finish(outcome)

    def _plan(
        self, con: duckdb.DuckDBPyConnection, group: list[CommitRequest]
    ) -> tuple[CommitPlan, list[list[AppendResult] | Exception]]:
        batches = [batch for request in group for batch in request.batches]
        ids = [event_id for batch in batches for event_id in batch.event_ids]
        streams = sorted({batch.stream_id for batch in batches})
        # One statement for the log head, the stream heads and (for a few ids) what the log
        # holds under the commit's event ids: statements, not rows, are what a commit pays.
        heads = (
            "SELECT 1, NULL, NULL, position, NULL, NULL, NULL, NULL, recorded_at "
            "FROM meta.log_head WHERE id = 1 UNION ALL "
            "SELECT 2, NULL, stream_id, version, NULL, NULL, NULL, NULL, NULL FROM streams "
            "WHERE list_contains(?, stream_id)"
        )
        if len(ids) <= _SMALL:
            lookup = ids if self._known is None else self._known.candidates(ids)
            rows = con.execute(
                f"SELECT 0, {_STORED_COLUMNS}, NULL FROM events WHERE event_id IN "
                f"(SELECT unnest(?::UUID[])) UNION ALL {heads}",
                [[str(uuid.UUID(int=i)) for i in lookup], streams],
            ).fetchall() if lookup else con.execute(heads, [streams]).fetchall()
        else:
            rows = [(0, *row, None) for row in self._stored(con, batches, ids)]
            rows += con.execute(heads, [streams]).fetchall()
        head, last_time = next((r[3], r[8]) for r in rows if r[0] == 1)
        return plan_group(
            group,
            existing={r[1].int: StoredRef(*r[2:8]) for r in rows if r[0] == 0},
            stream_versions={r[2]: r[3] for r in rows if r[0] == 2},
            head_position=head,
            last_recorded_at=last_time,
            now=dt.datetime.now(UTC),
        )

    def _stored(self, con: duckdb.DuckDBPyConnection, batches: Sequence[PreparedBatch],
                ids: list[int]) -> list[tuple]:
        """Stored rows among many event ids (`_STORED_COLUMNS`): those `KnownIds` cannot
        rule out, looked up by parameter, or all of them scanned from Arrow while the log
        is small."""
        if self._known is None:
            (n,) = con.execute("SELECT position FROM meta.log_head WHERE id = 1").fetchall()[0]
            if n >= BUILD_FROM:
                self._known = KnownIds(con)
        if self._known is not None:
            maybe = self._known.candidates(ids)
            if not maybe:
                return []
            return con.execute(f"SELECT {_STORED_COLUMNS} FROM events WHERE event_id IN "
                               "(SELECT unnest(?::UUID[]))",
                               [[str(uuid.UUID(int=i)) for i in maybe]]).fetchall()
        packed = b"".join(batch.event_id_bytes for batch in batches)
        con.register("_wl_ids", pa.table({"event_id": packed_uuid_array(packed)}))
        try:
            return con.execute(f"SELECT {_STORED_COLUMNS} FROM events WHERE event_id IN "
                               "(SELECT event_id FROM _wl_ids)").fetchall()
        finally:
            con.unregister("_wl_ids")

    @staticmethod
    def _write(con: duckdb.DuckDBPyConnection, plan: CommitPlan) -> None:
        if not plan.chunks:
            return
        n = sum(len(chunk.batch) for chunk in plan.chunks)
        if n <= _SMALL:
            # An edit's few rows bind as parameters in half the time an Arrow scan takes.
            marks = "(" + ", ".join("?" * len(LOG_SCHEMA)) + ")"
            con.execute("INSERT INTO events VALUES " + ", ".join([marks] * n),
                        [value for row in plan.rows() for value in row])
        else:
            con.register("_wl_rows", plan.to_arrow(uuid_ids=True))
            try:
                con.execute("INSERT INTO events SELECT * FROM _wl_rows")
            finally:
                con.unregister("_wl_rows")
        # New streams are inserted and known ones updated: an upsert costs several times
        # either (BENCHMARKS.md, concurrency).
        grown = [(s, v, p) for s, (v, p) in plan.stream_heads.items() if s in plan.known_streams]
        born = [(s, v, p) for s, (v, p) in plan.stream_heads.items()
                if s not in plan.known_streams]
        if born:
            con.execute(
                "INSERT INTO streams VALUES " + ", ".join(["(?, ?, ?)"] * len(born)),
                [value for head in born for value in head],
            )
        if len(grown) == 1:
            stream, version, position = grown[0]
            con.execute(
                "UPDATE streams SET version = ?, last_position = ? WHERE stream_id = ?",
                [version, position, stream],
            )
        elif grown:
            con.execute(
                "UPDATE streams SET version = g.version, last_position = g.last_position "
                "FROM (SELECT unnest(?::VARCHAR[]) AS stream_id, unnest(?::BIGINT[]) AS "
                "version, unnest(?::BIGINT[]) AS last_position) g "
                "WHERE streams.stream_id = g.stream_id",
                [list(column) for column in zip(*grown, strict=True)],
            )
        con.execute(
            "UPDATE meta.log_head SET position = ?, recorded_at = ? WHERE id = 1",
            [plan.head_position, plan.recorded_at],
        )

    def head_position(self) -> int:
        with self.reading() as cur:
            return cur.execute("SELECT position FROM meta.log_head WHERE id = 1").fetchall()[0][0]

    def close(self) -> None:
        if getattr(self, "_closed", True):
            return
        self._closed = True
        with self._write_lock, self._cursor_lock:
            self._cursor_root.close()
            self._con.close()
        self._release()


def _is_write_failure(error: duckdb.Error) -> bool:
    """A commit that failed on the file system (disk full, file too large, I/O error),
    not on a conflicting transaction."""
    text = str(error).lower()
    return isinstance(error, duckdb.IOException) or any(
        hint in text for hint in ("could not write", "no space", "file too large", "i/o error",
                                  "failed to write"))


def _first_line(error: BaseException) -> str:
    return str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
