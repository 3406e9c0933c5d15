"""``verify``: check a store's invariants from its files, reporting every fault found."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from store.artifacts import ArtifactStore
from store.duckdb_backend import DuckDBRecorder
from store.errors import SchemaError

_ARTIFACT_REF_RE = re.compile(r'"artifact":"([0-9a-f]{64})","kind":"(npy|npz)"')
_CHUNK = 20_000
"""Events read back at a time: a flight's per-frame events are a few KB each, so this
keeps what is held in memory near 100 MB however long the log."""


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


def verify_store(recorder: DuckDBRecorder, artifacts: ArtifactStore, inbox: Path) -> VerifyReport:
    """Run every check; none stops at the first fault."""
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

        n_invalid = 0
        examples: list[str] = []
        referenced: set[tuple[str, str]] = set()
        position = 0
        while position < (hi or 0):
            rows = cur.execute(
                "SELECT global_position, event_type, schema_version, payload::VARCHAR "
                "FROM events WHERE global_position > ? ORDER BY global_position LIMIT ?",
                [position, _CHUNK],
            ).fetchall()
            for gp, event_type, version, payload in rows:
                try:
                    recorder.schemas.validate_text(event_type, version, payload)
                except SchemaError as error:
                    n_invalid += 1
                    if len(examples) < 3:
                        examples.append(f"position {gp}: {error}")
                if '"artifact"' in payload:  # a substring test is ten times a regex's speed
                    referenced.update(_ARTIFACT_REF_RE.findall(payload))
            position = rows[-1][0] if rows else hi
        checks.append(
            Check("schemas", n_invalid == 0, f"{n_invalid} invalid payloads " + "; ".join(examples))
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
