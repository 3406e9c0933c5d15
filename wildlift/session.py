"""One store session per operation: how WildLIFT opens its store, reads it and appends.

A `Session` is opened once per CLI command, per box-tool server, per pipeline run and per
batch worker, and passed down to every service call of that operation (docs/architecture.md
§7). It holds the two rules that every stage, edit and export shares:

- **Reading.** ``with session.reading() as store:`` opens the store for one consistent
  read: writable when no other process holds it (the views are caught up first), else
  read-only, else the ``views/`` snapshot that the holding process keeps. Everything read
  inside one ``reading()`` sees one log position. Read functions (`wildlift.reads`) nest in
  it; outside one each opens its own.
- **Appending.** `Session.append` commits batches in one transaction or, while another
  process holds the store, writes them as one inbox segment that the holder commits.

A plain session opens the database only for the length of a read or an append, so a long
stage (a model over a video) never keeps other processes from writing. A held session
(`Session.hold`, the box tool and the pipeline) keeps it open for writing until closed:
its calls run on that store from any thread at once — each read in a transaction of its
own, so it sees one commit while others commit; appends that meet share a commit — while
its background thread ingests other processes' inbox segments and refreshes their
snapshot.
"""

from __future__ import annotations

import contextlib
import dataclasses
import getpass
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa

from store import (
    AlreadyOpenError,
    AppendBatch,
    AppendResult,
    ArtifactStore,
    IngestReport,
    SegmentRejectedError,
    Store,
    StoreLockedError,
    await_segment,
    write_segment,
)
from store.directory import MARKER
from wildlift.errors import InputError
from wildlift.registry import schema_registry
from wildlift.views import projectors

WRITE_WAIT_S = 2.0
"""How long a write waits for a database held by a short-lived reader."""

INBOX_WAIT_S = 5.0
"""How long an edit waits for the process holding the store to take its inbox segment
(the box tool takes the inbox every second)."""


def default_actor() -> str:
    """``user:<name>``: this process's user, the actor of what it appends."""
    try:
        return f"user:{getpass.getuser()}"
    except (KeyError, OSError):
        return "user:unknown"


def client_actor(client: str, user: str | None = None) -> str:
    """``user:<name>@<client>``: the actor of an edit made from one client (a browser tab)
    of a user (default this process's), so the history tells two tabs apart."""
    name = default_actor() if user is None else f"user:{user}"
    return f"{name}@{client}"


def init_store(path: Path) -> bool:
    """Create a store at ``path``; False if it already is one."""
    if (Path(path) / MARKER).exists():
        return False
    Store.init(
        path, schema_registry(), projectors=projectors(), default_actor=default_actor()
    ).close()
    return True


def open_store(path: Path, *, wait_s: float = WRITE_WAIT_S) -> Store:
    """The store at ``path`` opened for writing (the caller closes it)."""
    return Store.open(path, schema_registry(), projectors=projectors(), wait_s=wait_s,
                      default_actor=default_actor())


def open_for_reading(path: Path) -> Store:
    """Writable if free (views caught up), else read-only, else the snapshot."""
    try:
        return open_store(path, wait_s=0.0)
    except StoreLockedError:
        return Store.open(path, schema_registry(), projectors=projectors(), read_only=True,
                          snapshot_fallback=True)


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


class Session:
    """The store at ``path`` for one operation (see the module's docstring).

    Use `Session.open` (a plain session, which holds nothing between calls) or
    ``with Session.hold(path)`` (keeps the store open for writing until the block ends).
    """

    def __init__(self, path: Path | str, *, held: Store | None = None) -> None:
        self.path = Path(path)
        self.artifacts = ArtifactStore(self.path / "artifacts")
        self._held = held
        self._lock = threading.RLock()
        self._local = threading.local()

    # -- opening ------------------------------------------------------------------
    @classmethod
    def open(cls, path: Path | str) -> Session:
        """A plain session: each read or append opens the database for its own length."""
        return cls(path)

    @classmethod
    @contextlib.contextmanager
    def hold(cls, path: Path | str) -> Iterator[Session]:
        """A session that keeps the store open for writing for as long as this process
        serves it (the box tool, a pipeline run): a call costs its statements, not an open,
        a catch-up and a snapshot each. Another process's writes arrive through the inbox
        and its reads through the snapshot, both kept moving by the store's background
        thread."""
        try:
            store = open_store(Path(path))
        except AlreadyOpenError:
            raise InputError(f"{path}: this process already holds the store") from None
        store.start_background()
        session = cls(path, held=store)
        try:
            yield session
        finally:
            with session._lock:
                store.close()

    @property
    def held(self) -> bool:
        """Whether this session keeps the store open for writing (`Session.hold`)."""
        return self._held is not None

    @property
    def store(self) -> Store | None:
        """The held store (None for a plain session)."""
        return self._held

    def exists(self) -> bool:
        """Whether there is a store at the session's path yet."""
        return (self.path / MARKER).exists()

    # -- reading ------------------------------------------------------------------
    @contextlib.contextmanager
    def reading(self) -> Iterator[Store]:
        """The store, opened for one consistent read (see the module's docstring); nested
        calls in one thread share the outer one's."""
        current = getattr(self._local, "store", None)
        if current is not None:
            yield current
            return
        if self._held is not None:
            with self._held.read_transaction():
                self._local.store = self._held
                try:
                    yield self._held
                finally:
                    self._local.store = None
            return
        store = open_for_reading(self.path)
        self._local.store = store
        try:
            yield store
        finally:
            self._local.store = None
            store.close()

    @contextlib.contextmanager
    def operation(self) -> Iterator[None]:
        """One operation that reads, then appends what its reads decided (an edit): in a
        plain session, its reads and its append share one open of the store, where each
        would otherwise open and close it (an open and a close are most of a CLI edit's
        work). The store is opened for writing, waiting for a short-lived process as an
        append does; while another process holds it, the reads go where `reading` sends
        them and the append through the inbox, as ever. A held session needs nothing:
        each read is a snapshot of its own, and an append checks the versions its reads
        saw."""
        if self._held is not None or getattr(self._local, "store", None) is not None:
            yield
            return
        try:
            store = open_store(self.path)
        except StoreLockedError as locked:
            # Held: the append goes to the inbox without waiting for the lock again.
            self._local.locked = locked
            try:
                with self.reading():
                    yield
            finally:
                self._local.locked = None
            return
        self._local.store = store
        try:
            yield
        finally:
            self._local.store = None
            store.close()

    def query(self, sql: str, params: Sequence[Any] = (), **as_of: Any) -> pa.Table:
        """One read-only statement (``until=`` / ``until_time=`` read an earlier state)."""
        with self.reading() as store:
            return store.query(sql, list(params), **as_of)

    def rows(self, sql: str, params: Sequence[Any] = ()) -> list[dict[str, Any]]:
        """`query`'s rows as dicts."""
        return self.query(sql, params).to_pylist()

    def stream_version(self, stream_id: str) -> int:
        with self.reading() as store:
            return store.stream_version(stream_id)

    # -- appending ----------------------------------------------------------------
    def append(self, batches: Sequence[AppendBatch], *, wait_s: float = 0.0,
               actor: str | None = None) -> AppendOutcome:
        """Append ``batches`` in one transaction or, while another process holds the
        database, as one inbox segment that the holder commits in one transaction; waits
        up to ``wait_s`` for that (a `SegmentRejectedError` when the holder sets it aside,
        e.g. a stream moved past the expected version)."""
        if self._held is not None:
            return AppendOutcome(self._held.append_batches(batches))
        current = getattr(self._local, "store", None)
        if current is not None and current.writable:
            return AppendOutcome(current.append_batches(batches))
        # Known held (`operation` found it so): straight to the inbox, no second wait.
        locked: StoreLockedError | None = getattr(self._local, "locked", None)
        if locked is None:
            try:
                store = open_store(self.path)
            except StoreLockedError as error:
                locked = error
            else:
                with store:
                    return AppendOutcome(store.append_batches(batches))
        segment = write_segment(self.path / "inbox", batches, schema_registry(),
                                default_actor=actor or default_actor())
        try:
            ingested = await_segment(segment, wait_s) if wait_s > 0 else False
        except SegmentRejectedError as rejected:
            raise SegmentRejectedError(
                rejected.name, rejected.reason,
                f"process {locked.pid}, which holds the store,") from None
        return AppendOutcome(None, segment, locked.pid, ingested)

    def ingest_inbox(self) -> IngestReport:
        """Commit the inbox segments now (a held session; its background thread does it
        every second anyway)."""
        with self.writing() as store:
            return store.ingest_inbox()

    @contextlib.contextmanager
    def writing(self, *, wait_s: float = WRITE_WAIT_S) -> Iterator[Store]:
        """The store opened for writing (the held one, under the session's lock); a
        `StoreLockedError` when another process holds it."""
        if self._held is not None:
            with self._lock:
                yield self._held
            return
        with open_store(self.path, wait_s=wait_s) as store:
            yield store


SessionLike = Session | Path | str
"""What a service function takes: the operation's `Session`, or a store path for a call
that is an operation of its own (a script, a test)."""


def as_session(store: SessionLike) -> Session:
    """``store`` if it is a `Session`, else a plain session of that path (which holds
    nothing between calls, so it needs no closing)."""
    return store if isinstance(store, Session) else Session.open(Path(store))
