"""``verify``: check a store's invariants from its files, reporting every fault found."""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import os
import pickle
import re
import subprocess
import sys
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import jsonschema_rs

from store.artifacts import ArtifactStore
from store.duckdb_backend import DuckDBRecorder
from store.errors import SchemaError, StoreError
from store.schemas import SchemaRegistry

_ARTIFACT_REF_RE = re.compile(r'"artifact":"([0-9a-f]{64})","kind":"(npy|npz)"')
_CHUNK = 20_000
"""Events read back at a time: a flight's per-frame events are a few KB each, so this
keeps what is held in memory near 100 MB however long the log."""


PARALLEL_FROM = 100_000
"""From this many events `verify_store` checks payloads in worker processes: schema
validation is most of a long log's check, and holds the GIL."""


def _check_payloads(cur: Any, schemas: SchemaRegistry, head: int, workers: int | None
                    ) -> tuple[list[int], set[tuple[str, str]]]:
    """The positions of the payloads their schemas refuse, and the artifacts the log
    names; read in chunks, checked here or in ``workers`` processes."""
    if workers is None:
        workers = min(os.cpu_count() or 1, 4) if head > PARALLEL_FROM else 1

    def chunks() -> Iterator[list[tuple[int, str, int, str]]]:
        # Ranges of positions, not a sort: zone maps find a range, and every row with a
        # position up to the head is read once even where positions are damaged.
        for position in range(0, head, _CHUNK):
            rows = cur.execute(
                "SELECT global_position, event_type, schema_version, payload::VARCHAR "
                "FROM events WHERE global_position > ? AND global_position <= ?",
                [position, position + _CHUNK],
            ).fetchall()
            if rows:
                yield rows

    invalid: list[int] = []
    referenced: set[tuple[str, str]] = set()

    def merge(result: tuple[list[int], set[tuple[str, str]]]) -> None:
        invalid.extend(result[0])
        referenced.update(result[1])

    if workers <= 1:
        checker = _PayloadChecker(schemas.schema)
        for rows in chunks():
            merge(checker(rows))
        return sorted(invalid), referenced
    # Worker processes of their own (`python -m store.verify`), not a multiprocessing pool:
    # a pool's children import the caller's main module again, and a script without a
    # main guard would run its verify in each. A worker gets the schemas as plain JSON,
    # then one chunk at a time, and answers each before it gets the next.
    known = {(t, v): dict(schemas.schema(t, v)) for t in schemas.event_types
             for v in range(1, schemas.latest(t) + 1)}
    procs = [subprocess.Popen([sys.executable, "-m", "store.verify"], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE) for _ in range(workers)]
    try:
        for proc in procs:
            _send(proc, known)
        busy: collections.deque[subprocess.Popen[bytes]] = collections.deque()
        for rows in chunks():
            if len(busy) == len(procs):
                proc = busy.popleft()
                merge(_receive(proc))
            else:
                proc = procs[len(busy)]
            _send(proc, rows)
            busy.append(proc)
        while busy:
            merge(_receive(busy.popleft()))
    finally:
        for proc in procs:
            with contextlib.suppress(OSError):
                assert proc.stdin is not None
                proc.stdin.close()
        for proc in procs:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    return sorted(invalid), referenced


def _send(proc: subprocess.Popen[bytes], value: Any) -> None:
    assert proc.stdin is not None
    pickle.dump(value, proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
    proc.stdin.flush()


def _receive(proc: subprocess.Popen[bytes]) -> tuple[list[int], set[tuple[str, str]]]:
    assert proc.stdout is not None
    try:
        return pickle.load(proc.stdout)
    except EOFError:
        raise StoreError("a verify worker process ended early") from None


def _serve() -> None:
    """A worker: schemas first, then chunks, each answered in turn, until the input ends."""
    source, sink = sys.stdin.buffer, sys.stdout.buffer
    schemas = pickle.load(source)
    checker = _PayloadChecker(lambda t, v: schemas[(t, v)])
    while True:
        try:
            rows = pickle.load(source)
        except EOFError:
            return
        pickle.dump(checker(rows), sink, protocol=pickle.HIGHEST_PROTOCOL)
        sink.flush()


class _PayloadChecker:
    """Checks chunks of ``(position, event_type, version, payload text)`` rows."""

    def __init__(self, schema: Callable[[str, int], Mapping[str, Any]]) -> None:
        self._schema = schema
        self._validators: dict[tuple[str, int], Any] = {}

    def __call__(self, rows: list[tuple[int, str, int, str]]
                 ) -> tuple[list[int], set[tuple[str, str]]]:
        invalid, referenced = [], set()
        for gp, event_type, version, payload in rows:
            key = (event_type, version)
            validator = self._validators.get(key)
            if validator is None:
                try:
                    schema = self._schema(event_type, version)
                except (SchemaError, KeyError):
                    invalid.append(gp)
                    continue
                validator = self._validators[key] = jsonschema_rs.JsonTextValidator(
                    dict(schema))
            try:
                ok = validator.is_valid(payload)
            except ValueError:  # not JSON
                ok = False
            if not ok:
                invalid.append(gp)
            if '"artifact"' in payload:  # a substring test is ten times a regex's speed
                referenced.update(_ARTIFACT_REF_RE.findall(payload))
        return invalid, referenced


@dataclasses.dataclass(frozen=True, slots=True)
class Check:
    name: str
    ok: bool
    detail: str


@dataclasses.dataclass(frozen=True, slots=True)
class VerifyReport:
    checks: list[Check]

    @property
    def ok(self) -> bool:
        return all(check.ok for check in self.checks)

    @property
    def faults(self) -> list[Check]:
        return [check for check in self.checks if not check.ok]


def verify_store(recorder: DuckDBRecorder, artifacts: ArtifactStore, inbox: Path, *,
                 workers: int | None = None) -> VerifyReport:
    """Run every check; none stops at the first fault. ``workers`` processes check the
    payloads against their schemas (default: one per core for a log of more than
    `PARALLEL_FROM` events, else this process alone)."""
    cur = recorder.cursor()
    cur.execute("BEGIN TRANSACTION")  # one consistent view of the database
    checks: list[Check] = []

    def one(sql: str) -> tuple:
        return cur.execute(sql).fetchall()[0]

    try:
        n, lo, hi, distinct = one(
            "SELECT count(*), min(global_position), max(global_position), "
            "count(DISTINCT global_position) FROM events"
        )
        (head,) = one("SELECT position FROM meta.log_head WHERE id = 1")
        ok = n == distinct and (n == 0 or (lo == 1 and hi == n)) and head == (hi or 0)
        checks.append(Check("positions", ok, f"{n} events, positions {lo}..{hi}, head {head}"))

        (back,) = one(
            "SELECT count(*) FROM (SELECT recorded_at < lag(recorded_at) OVER "
            "(ORDER BY global_position) AS back FROM events) WHERE back"
        )
        checks.append(Check("timestamps", back == 0, f"{back} timestamps go backwards"))

        (ids,) = one("SELECT count(DISTINCT event_id) FROM events")
        checks.append(Check("event_ids", ids == n, f"{n - ids} duplicate event ids"))

        (bad_versions,) = one(
            "SELECT count(*) FROM (SELECT stream_version, row_number() OVER "
            "(PARTITION BY stream_id ORDER BY global_position) AS expected FROM events) "
            "WHERE stream_version != expected"
        )
        (bad_heads,) = one(
            "SELECT count(*) FROM (SELECT stream_id, max(stream_version) AS v, "
            "max(global_position) AS p FROM events GROUP BY stream_id) e "
            "FULL JOIN streams s USING (stream_id) "
            "WHERE e.v IS DISTINCT FROM s.version OR e.p IS DISTINCT FROM s.last_position"
        )
        checks.append(
            Check(
                "streams",
                bad_versions == 0 and bad_heads == 0,
                f"{bad_versions} events out of stream order, {bad_heads} stream heads wrong",
            )
        )

        triggers = {
            row[0]
            for row in cur.execute(
                "SELECT trigger_name FROM duckdb_triggers() WHERE table_name = 'events'"
            ).fetchall()
        }
        wanted = {"events_no_update", "events_no_delete"}
        checks.append(
            Check("append_only", wanted <= triggers, f"triggers present: {sorted(triggers)}")
        )

        invalid, referenced = _check_payloads(cur, recorder.schemas, hi or 0, workers)
        examples = []
        for gp in invalid[:3]:  # the objects' check words the error
            event_type, version, payload = cur.execute(
                "SELECT event_type, schema_version, payload::VARCHAR FROM events "
                "WHERE global_position = ?", [gp]).fetchall()[0]
            try:
                recorder.schemas.validate_text(event_type, version, payload)
            except SchemaError as error:
                examples.append(f"position {gp}: {error}")
        checks.append(
            Check("schemas", not invalid, f"{len(invalid)} invalid payloads " + "; ".join(examples))
        )

        (projections_ahead,) = one(
            f"SELECT count(*) FROM meta.projections WHERE position > {int(head)}"
        )
        checks.append(
            Check(
                "projections",
                projections_ahead == 0,
                f"{projections_ahead} projections ahead of the log",
            )
        )
        cur.execute("COMMIT")
    finally:
        cur.close()

    corrupt = artifacts.verify()
    missing = [sha for sha, kind in sorted(referenced) if not artifacts.path(sha, kind).exists()]
    count, size = artifacts.stats()
    checks.append(
        Check(
            "artifacts",
            not corrupt and not missing,
            f"{count} files ({size} bytes), {len(corrupt)} corrupt, "
            f"{len(missing)} referenced but missing, "
            f"{max(count - len(referenced) + len(missing), 0)} named by no event, "
            f"{len(artifacts.leftovers())} unfinished temp files (both harmless)"
            + (f": {corrupt[:3] + missing[:3]}" if corrupt or missing else ""),
        )
    )
    leftovers = list(inbox.glob(".tmp-*")) if inbox.is_dir() else []
    rejected = list((inbox / "rejected").glob("*.parquet")) if inbox.is_dir() else []
    pending = list(inbox.glob("seg-*.parquet")) if inbox.is_dir() else []
    # Rejected segments are set aside on purpose, not damage: reported, not a fault.
    checks.append(
        Check(
            "inbox",
            True,
            f"{len(pending)} pending, {len(rejected)} rejected, "
            f"{len(leftovers)} unfinished temp files (harmless)",
        )
    )
    return VerifyReport(checks)


if __name__ == "__main__":
    _serve()
