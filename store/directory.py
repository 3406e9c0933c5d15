"""A store is a directory: the log, its artifacts, its inbox and its snapshots.

```
<root>/store.json     marker and format version
<root>/events.duckdb  the log and the projection tables (one writer process)
<root>/artifacts/     content-addressed arrays
<root>/inbox/         segments from other processes; rejected/ beside reasons
<root>/views/         Parquet snapshots for readers while the database is held
```
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import json
import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import duckdb
import pyarrow as pa

from store.artifacts import ArtifactStore
from store.base import UTC, ReadFilter
from store.duckdb_backend import DuckDBRecorder, SqlRecorder
from store.errors import (
    ConcurrencyError,
    DuplicateEventError,
    NotAStoreError,
    SchemaError,
    SegmentError,
    StoreError,
    StoreFormatError,
    StoreLockedError,
)
from store.events import AppendBatch, AppendResult, NewEvent, RecordedEvent
from store.export import ExportReport, export_log
from store.fsutil import atomic_writer, fsync_dir
from store.inbox import pending_segments, read_segment
from store.projections import Changes, ProjectionRunner, Projector, project_as_of
from store.query import run_query, run_rows, tables_read
from store.schemas import SchemaRegistry
from store.snapshot import Manifest, SnapshotReader, write_snapshot
from store.verify import VerifyReport, verify_store

_log = logging.getLogger(__name__)

MARKER = "store.json"
STORE_FORMAT = "event-store"
FORMAT_VERSION = 1


@dataclasses.dataclass(frozen=True, slots=True)
class IngestReport:
    """What one pass over the inbox did."""

    ingested: list[tuple[str, int]]
    """``(segment, events)`` committed now."""
    skipped: list[str]
    """Segments found already ingested (a crash after commit); removed now."""
    rejected: list[tuple[str, str]]
    """``(segment, reason)`` moved to ``inbox/rejected/``."""

    @property
    def n_events(self) -> int:
        return sum(n for _, n in self.ingested)


def _read_marker(root: Path) -> dict[str, Any]:
    path = root / MARKER
    if not root.is_dir():
        raise NotAStoreError(f"{root} is not an event store (no such folder); initialise it first")
    try:
        marker = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise NotAStoreError(
            f"{root} is not an event store (no {MARKER}); initialise it first"
        ) from None
    except (OSError, ValueError) as error:
        raise NotAStoreError(f"{path} is damaged ({error})") from None
    if not isinstance(marker, dict) or marker.get("format") != STORE_FORMAT:
        raise NotAStoreError(f"{root} is not an event store ({MARKER} says {marker!r})")
    version = marker.get("format_version", 0)
    if not isinstance(version, int) or isinstance(version, bool):
        raise NotAStoreError(f"{path} is damaged (format_version {version!r} is not a number)")
    if version > FORMAT_VERSION:
        raise StoreFormatError(
            f"{root} has store format {marker['format_version']}, newer than this program "
            f"supports ({FORMAT_VERSION}); upgrade it"
        )
    return marker


class Store:
    """An event store directory opened for writing, for reading, or from its snapshot.

    Use ``Store.init`` and ``Store.open``; close it (or use ``with``) so the snapshot
    readers see the last commits.
    """

    def __init__(
        self,
        root: Path,
        recorder: SqlRecorder,
        projectors: Sequence[Projector],
    ) -> None:
        self.root = root
        self.recorder = recorder
        self.schemas = recorder.schemas
        self.artifacts = ArtifactStore(root / "artifacts")
        self.inbox = root / "inbox"
        self.views = root / "views"
        self.projectors = list(projectors)
        self._runner = (
            ProjectionRunner(recorder, self.projectors)
            if isinstance(recorder, DuckDBRecorder) and not recorder.read_only
            else None
        )
        if self._runner is not None:
            assert isinstance(recorder, DuckDBRecorder)
            recorder.on_write = self._runner.project_commit
        self._snapshot_position = -1
        self._snapshot_lock = threading.Lock()
        # One ingest pass at a time: a pass unlinks its segments after the snapshot, so a
        # second pass (the background thread beside a caller) would find them booked and
        # unlink them first, before the snapshot shows them.
        self._ingest_lock = threading.Lock()
        self._background: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False

    # -- opening ----------------------------------------------------------------
    @classmethod
    def init(
        cls,
        root: Path | str,
        schemas: SchemaRegistry,
        *,
        projectors: Sequence[Projector] = (),
        default_actor: str = "system",
    ) -> Store:
        """Create a store in ``root`` (new or empty folder) and open it for writing."""
        root = Path(root)
        if (root / MARKER).exists():
            raise StoreError(f"{root} is already a store")
        if root.exists() and (not root.is_dir() or any(root.iterdir())):
            raise NotAStoreError(f"{root} exists and is not an empty folder")
        for folder in ("artifacts", "inbox", "inbox/rejected", "views"):
            (root / folder).mkdir(parents=True, exist_ok=True)
        store = cls.open(
            root, schemas, projectors=projectors, default_actor=default_actor, _creating=True
        )
        marker = {
            "format": STORE_FORMAT,
            "format_version": FORMAT_VERSION,
            "created_at": dt.datetime.now(UTC).isoformat(),
        }
        # Written last: a folder without it was never a finished store.
        with atomic_writer(root / MARKER) as handle:
            handle.write(json.dumps(marker, indent=2).encode())
        return store

    @classmethod
    def open(
        cls,
        root: Path | str,
        schemas: SchemaRegistry,
        *,
        projectors: Sequence[Projector] = (),
        read_only: bool = False,
        snapshot_fallback: bool = False,
        wait_s: float = 0.0,
        default_actor: str = "system",
        _creating: bool = False,
    ) -> Store:
        """Open an existing store.

        Args:
            read_only: open the database read-only (no appends, no projection updates).
            snapshot_fallback: with ``read_only``, read ``views/`` when another process
                holds the database; ``store.snapshot_age`` then says how old it is.
            wait_s: how long to retry a database another process holds.

        Raises:
            NotAStoreError: ``root`` is not a store.
            StoreLockedError: the database is held (and no snapshot was asked for).
        """
        root = Path(root)
        if not _creating:
            _read_marker(root)
        path = root / "events.duckdb"
        if not _creating and not path.exists():
            # The marker is written after the database, so this log was lost, not unborn:
            # opening would start an empty one over the missing history.
            raise NotAStoreError(f"{root} has {MARKER} but no events.duckdb; restore the log "
                                 "from a backup")
        try:
            recorder: SqlRecorder = DuckDBRecorder(
                path, schemas, read_only=read_only, default_actor=default_actor, wait_s=wait_s
            )
        except StoreLockedError as locked:
            if not (read_only and snapshot_fallback):
                raise
            try:
                recorder = SnapshotReader(root / "views", schemas)
            except StoreError:
                raise locked from None  # held, and no snapshot to read instead
        store = cls(root, recorder, projectors)
        try:
            store._since_snapshot()
            store.catch_up()
        except BaseException:
            recorder.close()
            raise
        return store

    def _since_snapshot(self) -> None:
        """What the snapshot lacks, known at open: nothing when it is at the log's head
        (its tables are then the database's, a catch-up aside), else every table."""
        if self._runner is None:
            return
        try:
            manifest = Manifest.load(self.views)
        except StoreError:
            manifest = None
        if manifest is not None and manifest.position == self.head_position():
            self._snapshot_position = manifest.position
        else:
            self._runner.mark_changed()

    @property
    def writable(self) -> bool:
        return self._runner is not None

    @property
    def snapshot_age(self) -> dt.timedelta | None:
        """Age of the snapshot being read, or None when reading the database itself."""
        return self.recorder.age if isinstance(self.recorder, SnapshotReader) else None

    def _writer(self) -> DuckDBRecorder:
        if self._runner is None:
            raise StoreError(f"{self.root} is open read-only")
        assert isinstance(self.recorder, DuckDBRecorder)
        return self.recorder

    def read_transaction(self) -> contextlib.AbstractContextManager[None]:
        """Every read of this thread inside the block (queries, versions, the head) sees one
        committed state, while other threads go on committing."""
        return self.recorder.read_transaction()

    # -- writing ----------------------------------------------------------------
    def append(
        self, stream_id: str, events: Sequence[NewEvent], *, expected_version: int | None = None
    ) -> AppendResult:
        """Append to one stream (see ``Recorder.append``)."""
        return self._writer().append(stream_id, events, expected_version=expected_version)

    def append_batches(self, batches: Sequence[AppendBatch]) -> list[AppendResult]:
        """Append batches to several streams in one transaction."""
        return self._writer().append_batches(batches)

    def ingest_inbox(self) -> IngestReport:
        """Commit every pending inbox segment exactly once, oldest first.

        A committed segment leaves the inbox only once the snapshot shows it, so that the
        process that wrote it, seeing it gone, reads its own write from ``views/`` next.
        """
        with self._ingest_lock:
            return self._ingest_pass()

    def _ingest_pass(self) -> IngestReport:
        writer = self._writer()
        committed: list[Path] = []
        ingested: list[tuple[str, int]] = []
        skipped: list[str] = []
        rejected: list[tuple[str, str]] = []
        for path in pending_segments(self.inbox):
            with writer.write_lock:
                with writer.reading() as cur:
                    done = cur.execute(
                        "SELECT count(*) FROM meta.ingested_segments WHERE name = ?", [path.name]
                    ).fetchall()[0][0]
                if done:
                    path.unlink()
                    skipped.append(path.name)
                    continue
                try:
                    segment = read_segment(path, self.schemas)

                    def book(
                        con: duckdb.DuckDBPyConnection, results: list[AppendResult], segment=segment
                    ) -> None:
                        new = [r for r in results if r.n_events and not r.duplicate]
                        con.execute(
                            "INSERT INTO meta.ingested_segments VALUES (?, ?, ?, ?, ?, ?)",
                            [
                                segment.name,
                                segment.sha256,
                                sum(r.n_events for r in new),
                                min((r.first_position for r in new), default=0),
                                max((r.last_position for r in new), default=0),
                                dt.datetime.now(UTC),
                            ],
                        )

                    results = writer.commit(segment.batches, hook=book)
                except (SegmentError, SchemaError, ConcurrencyError, DuplicateEventError) as error:
                    self._reject(writer, path, str(error))
                    rejected.append((path.name, str(error)))
                    continue
                committed.append(path)
                ingested.append((path.name, sum(r.n_events for r in results if not r.duplicate)))
        if committed:
            # Bookkept as ingested already: a crash before the unlink only leaves a
            # segment that the next pass skips.
            self.write_snapshot()
            for path in committed:
                path.unlink()
        if ingested or skipped or rejected:
            fsync_dir(self.inbox)
        return IngestReport(ingested, skipped, rejected)

    def _reject(self, writer: DuckDBRecorder, path: Path, reason: str) -> None:
        folder = self.inbox / "rejected"
        folder.mkdir(exist_ok=True)
        with atomic_writer(folder / f"{path.name}.reason") as handle:
            handle.write((reason + "\n").encode())
        path.replace(folder / path.name)
        fsync_dir(folder)
        with writer.transaction() as con:
            con.execute(
                "INSERT INTO meta.rejected_segments VALUES (?, ?, ?)",
                [path.name, reason, dt.datetime.now(UTC)],
            )

    # -- projections ------------------------------------------------------------
    def catch_up(self) -> dict[str, int]:
        """Bring every projection up to the log's head."""
        return self._runner.catch_up() if self._runner else {}

    def _current(self) -> None:
        """Catch up only if a projection may be behind (commits fold their own events)."""
        if self._runner is not None and self._runner.lagging:
            self._runner.catch_up()

    def rebuild(self, name: str | None = None) -> dict[str, int]:
        """Refold one projection (or all) from position 0."""
        if self._runner is None:
            raise StoreError(f"{self.root} is open read-only")
        return self._runner.rebuild(name)

    def project_as_of(
        self, *, until: int | None = None, until_time: dt.datetime | None = None
    ) -> duckdb.DuckDBPyConnection:
        """The projections as they were at a position or a time (in memory)."""
        return project_as_of(self.recorder, self.projectors, until=until, until_time=until_time)

    # -- reading ----------------------------------------------------------------
    def read(self, **where: Any) -> list[RecordedEvent]:
        return self.recorder.read(**where)

    def read_arrow(self, **where: Any) -> pa.Table:
        return self.recorder.read_arrow(**where)

    def stream_version(self, stream_id: str) -> int:
        return self.recorder.stream_version(stream_id)

    def head_position(self) -> int:
        return self.recorder.head_position()

    def query(
        self,
        sql: str,
        params: Sequence[Any] | None = None,
        *,
        until: int | None = None,
        until_time: dt.datetime | None = None,
    ) -> pa.Table:
        """Run one read-only statement over the log, ``streams`` and the projections.

        With ``until`` or ``until_time`` the statement sees all of them as they were at
        that position or time (rebuilt in memory from the log).
        """
        if until is None and until_time is None:
            self._current()
            with self.recorder.reading() as cur:
                return run_query(cur, sql, params)
        # Only what the statement reads is rebuilt: a projection it does not name, and the
        # log itself, would cost their whole fold or read for nothing.
        names = tables_read(sql)
        needed = [p for p in self.projectors if any(t.lower() in names for t in p.tables)]
        cur = project_as_of(self.recorder, needed, until=until, until_time=until_time)
        if names & {"events", "streams"}:
            cur.register(
                "events", self.recorder.read_raw(ReadFilter(until=until, until_time=until_time))
            )
            cur.execute(
                "CREATE VIEW streams AS SELECT stream_id, max(stream_version) AS version, "
                "max(global_position) AS last_position FROM events GROUP BY stream_id"
            )
        try:
            return run_query(cur, sql, params)
        finally:
            cur.close()

    def rows(self, sql: str, params: Sequence[Any] | None = None) -> list[dict[str, Any]]:
        """`query`'s rows as dicts of DuckDB's Python values, for reads of a few rows (no
        time travel)."""
        self._current()
        with self.recorder.reading() as cur:
            return run_rows(cur, sql, params)

    def stats(self) -> dict[str, Any]:
        """Counts a person wants to see first."""
        self._current()
        with self.recorder.reading() as cur:
            n, streams, first, last = cur.execute(
                "SELECT count(*), count(DISTINCT stream_id), min(recorded_at), max(recorded_at) "
                "FROM events"
            ).fetchall()[0]
            by_type = dict(
                cur.execute(
                    "SELECT event_type, count(*) FROM events GROUP BY 1 ORDER BY 1"
                ).fetchall()
            )
            by_kind = dict(
                cur.execute(
                    "SELECT split_part(stream_id, ':', 1), count(DISTINCT stream_id) FROM events "
                    "GROUP BY 1 ORDER BY 1"
                ).fetchall()
            )
        n_artifacts, artifact_bytes = self.artifacts.stats()
        out: dict[str, Any] = {
            "store": str(self.root),
            "events": n,
            "head_position": self.head_position(),
            "streams": streams,
            "streams_by_kind": by_kind,
            "events_by_type": by_type,
            "first_recorded_at": first.isoformat() if first else None,
            "last_recorded_at": last.isoformat() if last else None,
            "artifacts": n_artifacts,
            "artifact_bytes": artifact_bytes,
            "inbox_pending": len(pending_segments(self.inbox)),
            "inbox_rejected": len(list((self.inbox / "rejected").glob("*.parquet"))),
            "projections": self._runner.positions() if self._runner else {},
        }
        db = self.root / "events.duckdb"
        out["database_bytes"] = db.stat().st_size if db.exists() else 0
        if self.snapshot_age is not None:
            out["snapshot_age_s"] = round(self.snapshot_age.total_seconds(), 1)
        return out

    def verify(self, *, workers: int | None = None) -> VerifyReport:
        """Check ordering, stream versions, schemas, triggers, artifacts, projections;
        ``workers`` processes check the payloads (default: as `verify_store` decides)."""
        if not isinstance(self.recorder, DuckDBRecorder):
            raise StoreError("verify needs the database itself, not a snapshot")
        return verify_store(self.recorder, self.artifacts, self.inbox, workers=workers)

    def export_parquet(
        self, out: Path | str, *, labels: tuple[str, str] = ("kind", "key")
    ) -> ExportReport:
        """Write the whole log as a Parquet dataset partitioned by stream kind and key."""
        with self.recorder.reading() as cur:
            return export_log(cur, Path(out), labels=labels)

    # -- snapshots and background work ----------------------------------------
    def write_snapshot(self) -> Manifest:
        """Refresh ``views/`` for readers in other processes: the log's new rows, and the
        tables that changed since the last refresh."""
        writer = self._writer()
        runner = self._runner
        assert runner is not None
        with self._snapshot_lock:
            tables = [t for p in self.projectors for t in p.tables]
            keys = {t: p.partition_key for p in self.projectors if p.partition_key
                    for t in p.tables}
            taken: Changes = {}

            def changed() -> Changes:
                taken.update(runner.take_changed())
                return taken

            try:
                manifest = write_snapshot(self.views, writer, tables, self.catch_up(),
                                          changed=changed, keys=keys)
            except BaseException:
                runner.merge_changed(taken)  # not written: the next refresh does
                raise
            self._snapshot_position = manifest.position
            return manifest

    def _snapshot_stale(self) -> bool:
        """Whether the log moved since the snapshot, or a projection was rebuilt (a new
        projector version at open changes its tables without an event)."""
        return self.writable and (self.head_position() != self._snapshot_position
                                  or self._runner is not None and self._runner.has_changes())

    def start_background(self, *, interval_s: float = 1.0) -> None:
        """Ingest the inbox and refresh the snapshot every ``interval_s`` (a daemon thread).

        For long-lived writers such as the annotation server; short-lived ones rely on
        ``close``. The refresh is debounced: it runs when the log has been quiet for one
        interval, or at least every ten intervals while appends keep coming.
        """
        self._writer()
        if self._background is not None:
            return
        self._stop.clear()

        def loop() -> None:
            last_head, stale_since = self.head_position(), None
            while not self._stop.wait(interval_s):
                try:
                    self.ingest_inbox()
                    head = self.head_position()
                    if head != self._snapshot_position:
                        stale_since = stale_since or time.monotonic()
                        quiet = head == last_head
                        overdue = time.monotonic() - stale_since > 10 * interval_s
                        if quiet or overdue:
                            self.write_snapshot()
                            stale_since = None
                    last_head = head
                except Exception:  # keep serving; the next pass retries
                    _log.exception("background ingest or snapshot of %s failed", self.root)

        self._background = threading.Thread(target=loop, name="store-background", daemon=True)
        self._background.start()

    def stop_background(self) -> None:
        if self._background is not None:
            self._stop.set()
            self._background.join()
            self._background = None

    def close(self) -> None:
        """Stop background work, refresh the snapshot if it is stale, release the file."""
        if self._closed:
            return
        self._closed = True
        self.stop_background()
        try:
            if self._snapshot_stale():
                self.write_snapshot()
        finally:
            self.recorder.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
