"""Projections: DuckDB tables folded from the log, kept up to date incrementally.

A projector consumes events in global order and owns some tables. The runner keeps,
per projector, the last global position it applied (``meta.projections``), in the same
transaction as the rows it wrote, so a crash never leaves a projection ahead of or
behind its bookkeeping. Once caught up, the projections fold each commit's events in that
commit's own transaction (`ProjectionRunner.project_commit`): a committed state never
has its views behind its log. A projector whose ``version`` changes is rebuilt from zero,
and a rebuild gives exactly the tables that incremental updates gave (tested).
"""

from __future__ import annotations

import abc
import contextlib
import datetime as dt
from collections.abc import Iterator, Sequence
from typing import ClassVar

import duckdb
import pyarrow as pa
import pyarrow.compute as pc

from store.base import UTC, CommitPlan, Recorder, upcast_table
from store.duckdb_backend import DuckDBRecorder
from store.errors import StoreError


@contextlib.contextmanager
def registered(con: duckdb.DuckDBPyConnection, name: str, table: pa.Table) -> Iterator[str]:
    """Expose an Arrow table to SQL as ``name`` for the duration of the block."""
    con.register(name, table)
    try:
        yield name
    finally:
        con.unregister(name)


class Projector(abc.ABC):
    """Folds events into tables. Subclasses set the class attributes below."""

    name: ClassVar[str]
    """Unique name, recorded in ``meta.projections``."""
    version: ClassVar[int] = 1
    """Bump when the tables or the folding change: the projection is rebuilt."""
    tables: ClassVar[tuple[str, ...]]
    """The tables this projector owns (dropped on rebuild)."""
    event_types: ClassVar[tuple[str, ...] | None] = None
    """The event types it reads; None for all."""

    @abc.abstractmethod
    def create(self, con: duckdb.DuckDBPyConnection) -> None:
        """Create the (empty) tables."""

    @abc.abstractmethod
    def apply(self, con: duckdb.DuckDBPyConnection, events: pa.Table) -> None:
        """Fold ``events`` (``LOG_SCHEMA``, upcast, global order) into the tables."""

    def drop(self, con: duckdb.DuckDBPyConnection) -> None:
        for table in self.tables:
            con.execute(f"DROP TABLE IF EXISTS {table}")

    def tables_changed(self, event_types: set[str]) -> tuple[str, ...]:
        """The tables that folding events of these types can change: the snapshot
        rewrites only those (default: all of the projector's)."""
        return self.tables

    partition_key: ClassVar[str | None] = None
    """A column of the projector's tables whose values split them into parts that change
    apart (WildLIFT's ``video_id``): the snapshot keeps a file per value, and a refresh
    rewrites the parts `partitions` names. None: a table is one part."""

    def partitions(self, events: pa.Table) -> set[str] | None:
        """The `partition_key` values of the rows folding ``events`` can change; None for
        any (the default)."""
        return None


Changes = dict[str, set[str] | None]
"""``{table: partition key values changed, or None for the whole table}``."""


def _check_unique(projectors: Sequence[Projector]) -> None:
    names = [p.name for p in projectors]
    if len(set(names)) != len(names):
        raise StoreError(f"projector names must be unique, got {names}")


def fold(
    source: Recorder,
    projector: Projector,
    *,
    after: int,
    until: int,
    chunk: int,
) -> Iterator[tuple[pa.Table, int]]:
    """Yield ``(events, position reached)`` chunks of ``source`` for ``projector``."""
    position = after
    while position < until:
        events = source.read_arrow(
            after=position, until=until, event_types=projector.event_types, limit=chunk
        )
        position = (
            events.column("global_position")[-1].as_py() if events.num_rows == chunk else until
        )
        yield events, position


def _select(backlog: pa.Table, projector: Projector, after: int) -> pa.Table:
    """The events of ``backlog`` past ``after`` that ``projector`` reads, in order."""
    keep = pc.greater(backlog.column("global_position"), after)
    if projector.event_types is not None:
        keep = pc.and_(keep, pc.is_in(backlog.column("event_type"),
                                      pa.array(projector.event_types, pa.string())))
    return backlog.filter(keep)


class ProjectionRunner:
    """Keeps projections of a DuckDB-backed log current (the writer's side)."""

    def __init__(
        self, recorder: DuckDBRecorder, projectors: Sequence[Projector], *, chunk: int = 200_000
    ) -> None:
        _check_unique(projectors)
        self.recorder = recorder
        self.projectors = {p.name: p for p in projectors}
        self.chunk = chunk
        self.lagging = True
        """Whether a projection may be behind the log (until `catch_up` has run; again when
        a commit found one that was not current)."""
        self._changed: Changes = {}

    def has_changes(self) -> bool:
        """Whether anything was folded into (or rebuilt) since `take_changed` last ran."""
        return bool(self._changed)

    def take_changed(self) -> Changes:
        """What was folded into (or rebuilt) since the last call."""
        changed, self._changed = self._changed, {}
        return changed

    def mark_changed(self, tables: Sequence[str] | None = None) -> None:
        """Count ``tables`` (default: every projection's) as changed throughout."""
        names = tables if tables is not None else [
            t for p in self.projectors.values() for t in p.tables]
        self._changed.update(dict.fromkeys(names))

    def merge_changed(self, changes: Changes) -> None:
        """Count ``changes`` (what `take_changed` gave) as changed again."""
        for table, parts in changes.items():
            self._add(table, parts)

    def _add(self, table: str, parts: set[str] | None) -> None:
        if table in self._changed and self._changed[table] is None:
            return
        if parts is None:
            self._changed[table] = None
        else:
            self._changed.setdefault(table, set()).update(parts)  # type: ignore[union-attr]

    def _folded(self, projector: Projector, events: pa.Table) -> None:
        types = set(pc.unique(events.column("event_type")).to_pylist())
        parts = projector.partitions(events) if projector.partition_key is not None else None
        for table in projector.tables_changed(types):
            self._add(table, parts)

    def positions(self) -> dict[str, tuple[int, int]]:
        """``{name: (version, position)}`` as recorded."""
        with self.recorder.reading() as cur:
            rows = cur.execute("SELECT name, version, position FROM meta.projections").fetchall()
        return {name: (version, position) for name, version, position in rows}

    def catch_up(self) -> dict[str, int]:
        """Apply every committed event each projector has not seen; returns positions."""
        # Serialised with all writes of this process: two threads catching up at once
        # would otherwise both fold the same events.
        with self.recorder.write_lock:
            reached = self._catch_up()
            self.lagging = False
            return reached

    def project_commit(self, con: duckdb.DuckDBPyConnection, plan: CommitPlan) -> None:
        """Fold a commit's new events, in its transaction, into every projection that was
        at the log's head before it; one that was not is left to `catch_up`."""
        before = plan.chunks[0].first_position - 1
        state = {name: (version, position) for name, version, position in con.execute(
            "SELECT name, version, position FROM meta.projections").fetchall()}
        current = [p for name, p in self.projectors.items()
                   if state.get(name) == (p.version, before)]
        if len(current) < len(self.projectors):
            self.lagging = True
        if not current:
            return
        events = upcast_table(plan.to_arrow(), self.recorder.schemas)
        for projector in current:
            mine = _select(events, projector, before)
            if mine.num_rows:
                projector.apply(con, mine)
                self._folded(projector, mine)
        # Their rows exist (they were current): an update, several times cheaper than an
        # upsert.
        con.execute("UPDATE meta.projections SET position = ?, updated_at = ? WHERE "
                    "list_contains(?, name)", [plan.head_position, dt.datetime.now(UTC),
                                               [p.name for p in current]])

    def _catch_up(self) -> dict[str, int]:
        head = self.recorder.head_position()
        state = self.positions()
        reached = {}
        pending = []
        for name, projector in self.projectors.items():
            version, start = state.get(name, (None, 0))
            if version != projector.version:
                self._reset(projector)
                start = 0
            reached[name] = start
            if start < head:
                pending.append((projector, start))
        if not pending:
            return reached
        if all(head - start <= self.chunk for _, start in pending):
            # The usual case, a few new events: one read of the backlog and one
            # transaction (one fsync) for every projector, not one each.
            backlog = self.recorder.read_arrow(
                after=min(start for _, start in pending), until=head, limit=self.chunk
            )
            with self.recorder.transaction() as con:
                for projector, start in pending:
                    events = _select(backlog, projector, start)
                    if events.num_rows:
                        projector.apply(con, events)
                        self._folded(projector, events)
                    reached[projector.name] = head
                self._record_many(con, [(p, head) for p, _ in pending])
            return reached
        for projector, start in pending:
            for events, position in fold(
                self.recorder, projector, after=start, until=head, chunk=self.chunk
            ):
                with self.recorder.transaction() as con:
                    if events.num_rows:
                        projector.apply(con, events)
                        self._folded(projector, events)
                    self._record(con, projector, position)
                reached[projector.name] = position
        return reached

    def rebuild(self, name: str | None = None) -> dict[str, int]:
        """Drop and refold one projection (or all) from position 0."""
        targets = [self.projectors[name]] if name else list(self.projectors.values())
        if name and name not in self.projectors:
            raise StoreError(f"unknown projection {name!r} (known: {sorted(self.projectors)})")
        with self.recorder.write_lock:
            for projector in targets:
                self._reset(projector)
            return self._catch_up()

    def _reset(self, projector: Projector) -> None:
        with self.recorder.transaction() as con:
            projector.drop(con)
            projector.create(con)
            self._record(con, projector, 0)
        self.mark_changed(projector.tables)

    @staticmethod
    def _record_many(
        con: duckdb.DuckDBPyConnection, reached: Sequence[tuple[Projector, int]]
    ) -> None:
        now = dt.datetime.now(UTC)
        values = ", ".join("(?, ?, ?, ?)" for _ in reached)
        con.execute(
            f"INSERT INTO meta.projections VALUES {values} ON CONFLICT (name) DO UPDATE SET "
            "version = excluded.version, position = excluded.position, "
            "updated_at = excluded.updated_at",
            [v for p, position in reached for v in (p.name, p.version, position, now)],
        )

    @staticmethod
    def _record(con: duckdb.DuckDBPyConnection, projector: Projector, position: int) -> None:
        con.execute(
            "INSERT INTO meta.projections VALUES (?, ?, ?, ?) ON CONFLICT (name) DO UPDATE SET "
            "version = excluded.version, position = excluded.position, "
            "updated_at = excluded.updated_at",
            [projector.name, projector.version, position, dt.datetime.now(UTC)],
        )


def project_as_of(
    source: Recorder,
    projectors: Sequence[Projector],
    *,
    until: int | None = None,
    until_time: dt.datetime | None = None,
    chunk: int = 200_000,
) -> duckdb.DuckDBPyConnection:
    """Fold the log up to a position or a time into a fresh in-memory database.

    Returns the connection; its tables are the projections "as of" that point.
    """
    _check_unique(projectors)
    if until_time is not None:
        last = source.position_at(until_time)
        until = last if until is None else min(until, last)
    head = source.head_position() if until is None else min(until, source.head_position())
    con = duckdb.connect()
    con.execute("SET TimeZone = 'UTC'")
    for projector in projectors:
        projector.create(con)
        for events, _ in fold(source, projector, after=0, until=head, chunk=chunk):
            if events.num_rows:
                projector.apply(con, events)
    return con
