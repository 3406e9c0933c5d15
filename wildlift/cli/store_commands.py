"""``wildlift store ...`` and ``wildlift query``."""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import sys
from pathlib import Path
from typing import Any

import click
from rich.console import Console
from rich.table import Table

from wildlift import service
from wildlift.cli import CONTEXT_SETTINGS, WildliftGroup
from wildlift.cli.options import store_option


def _json_default(value: Any) -> str:
    return value.isoformat() if isinstance(value, dt.datetime | dt.date) else str(value)


def _note_snapshot(age: dt.timedelta | None) -> None:
    if age is not None:
        click.echo(
            f"note: the store is held by another process; read its snapshot from "
            f"{age.total_seconds():.0f} s ago",
            err=True,
        )


def _table(columns: list[str], rows: list[list[Any]]) -> None:
    table = Table(*columns, show_lines=False)
    for row in rows:
        table.add_row(*(_cell(value) for value in row))
    Console(width=200 if not sys.stdout.isatty() else None).print(table)


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, dict | list):
        return json.dumps(value, sort_keys=True, default=_json_default)
    return _json_default(value) if isinstance(value, dt.datetime) else str(value)


@click.group(cls=WildliftGroup, context_settings=CONTEXT_SETTINGS)
def store() -> None:
    """The event store: create, append, read, check and export it.

    Example:

    \b
        wildlift store init --store ./survey
    """


@store.command()
@store_option
def init(store_path: Path) -> None:
    """Create an empty store in a new or empty folder.

    Example:

    \b
        wildlift store init --store ./survey
    """
    created = service.init_store(store_path)
    click.echo(f"{'created' if created else 'already a store:'} {store_path}")


@store.command()
@store_option
@click.option("--stream", "stream_id", required=True, help="Stream id, e.g. video:v1.")
@click.option(
    "--expected-version",
    type=click.IntRange(min=0),
    default=None,
    help="Fail unless the stream is at this version (0: no events yet).",
)
@click.argument("file", type=click.Path(path_type=Path, dir_okay=False, exists=True))
def append(store_path: Path, stream_id: str, expected_version: int | None, file: Path) -> None:
    """Append the events of a JSONL file to one stream, all or none.

    Each line is an object with event_type, schema_version and payload, and optionally
    event_id (a UUID: appending it again is a no-op), actor, correlation_id and
    causation_id. When another process holds the store, the events go to its inbox.

    Example:

    \b
        wildlift store append --store ./survey --stream video:v1 note.jsonl

    with note.jsonl holding lines like {"event_type": "NoteAdded", "schema_version": 1,
    "payload": {"video_id": "v1", "text": "zebra limps"}}.
    """
    outcome = service.append_file(store_path, stream_id, file, expected_version)
    if outcome.results is not None:
        r = outcome.results[0]
        if r.duplicate:
            click.echo(
                f"already stored: {r.n_events} events at positions "
                f"{r.first_position}..{r.last_position} (no-op)"
            )
        else:
            click.echo(
                f"appended {r.n_events} events to {r.stream_id} (now version "
                f"{r.stream_version}), positions {r.first_position}..{r.last_position}"
            )
    else:
        holder = f"process {outcome.held_by}" if outcome.held_by else "another process"
        click.echo(
            f"the store is held by {holder}: wrote inbox segment {outcome.segment}; "
            "the holder ingests it, or run `wildlift store ingest` once it is free"
        )


@store.command()
@store_option
@click.option("--stream", "stream_id", default=None, help="Only this stream.")
@click.option(
    "--from",
    "start",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="First global position to show.",
)
@click.option(
    "--as-of",
    default=None,
    help="Show the log as it was at a global position or an ISO time (UTC).",
)
@click.option("--limit", type=click.IntRange(min=1), default=None, help="At most this many.")
@click.option(
    "--format", "fmt", type=click.Choice(["jsonl", "table"]), default="table", show_default=True
)
def log(
    store_path: Path,
    stream_id: str | None,
    start: int,
    as_of: str | None,
    limit: int | None,
    fmt: str,
) -> None:
    """Print events in global order, payloads upcast to their latest version.

    Example:

    \b
        wildlift store log --store ./survey --stream video:v1 --as-of 120 --format jsonl
    """
    rows, age = service.read_log(
        store_path, stream_id=stream_id, start=start, as_of=as_of, limit=limit
    )
    _note_snapshot(age)
    if fmt == "jsonl":
        for row in rows:
            click.echo(json.dumps(row, sort_keys=True, default=_json_default))
        return
    columns = [
        "global_position",
        "stream_id",
        "stream_version",
        "event_type",
        "schema_version",
        "actor",
        "recorded_at",
        "payload",
    ]
    _table(columns, [[row[c] for c in columns] for row in rows])


@store.command()
@store_option
def stats(store_path: Path) -> None:
    """Counts of events, streams, types, artifacts, inbox and projections.

    Example:

    \b
        wildlift store stats --store ./survey
    """
    click.echo(
        json.dumps(service.stats(store_path), indent=2, sort_keys=True, default=_json_default)
    )


@store.command()
@store_option
def verify(store_path: Path) -> None:
    """Check positions, stream versions, ids, schemas, triggers, artifacts; exit 1 on a fault.

    Example:

    \b
        wildlift store verify --store ./survey
    """
    report = service.verify(store_path)
    for check in report.checks:
        click.echo(f"{'ok   ' if check.ok else 'FAULT'} {check.name}: {check.detail}")
    if not report.ok:
        raise click.ClickException(
            f"{len(report.faults)} check(s) failed: "
            + ", ".join(check.name for check in report.faults)
        )


@store.command()
@store_option
def ingest(store_path: Path) -> None:
    """Commit the segments other processes left in the inbox, each exactly once.

    Example:

    \b
        wildlift store ingest --store ./survey
    """
    report = service.ingest(store_path)
    click.echo(
        f"ingested {len(report.ingested)} segments ({report.n_events} events), "
        f"{len(report.skipped)} already done, {len(report.rejected)} rejected"
    )
    for name, reason in report.rejected:
        click.echo(f"rejected {name}: {reason}", err=True)
    if report.rejected:
        raise click.ClickException(
            f"{len(report.rejected)} segment(s) set aside in {store_path / 'inbox' / 'rejected'}"
        )


@store.command("export-parquet")
@store_option
@click.argument("out", type=click.Path(path_type=Path, file_okay=False))
def export_parquet(store_path: Path, out: Path) -> None:
    """Write the whole log as Parquet partitioned by stream kind and video.

    Readable by DuckDB (read_parquet('OUT/**/*.parquet', hive_partitioning=true)),
    Polars, Spark or Trino.

    Example:

    \b
        wildlift store export-parquet --store ./survey ./survey-log
    """
    report, age = service.export_parquet(store_path, out)
    _note_snapshot(age)
    click.echo(f"wrote {report.n_events} events in {len(report.files)} files to {report.out}")


@click.command(context_settings=CONTEXT_SETTINGS)
@store_option
@click.argument("sql")
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["table", "csv", "json"]),
    default="table",
    show_default=True,
)
@click.option(
    "--as-of",
    default=None,
    help="See the log and views as they were at a global position or an ISO time (UTC).",
)
def query(store_path: Path, sql: str, fmt: str, as_of: str | None) -> None:
    """Run one read-only SQL statement over the log and the views.

    Tables: events, streams, notes (and the views later stages add).

    Example:

    \b
        wildlift query --store ./survey "SELECT event_type, count(*) FROM events GROUP BY 1"

        wildlift query --store ./survey --as-of 2026-12-01T12:00 "SELECT * FROM notes"
    """
    result = service.query(store_path, sql, as_of)
    columns, rows = result.columns, result.rows
    _note_snapshot(result.snapshot_age)
    for note in result.notes:
        click.echo(f"note: {note}", err=True)
    if fmt == "json":
        records = [dict(zip(columns, row, strict=True)) for row in rows]
        click.echo(json.dumps(records, indent=2, default=_json_default))
    elif fmt == "csv":
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(columns)
        writer.writerows([_cell(value) for value in row] for row in rows)
        click.echo(buffer.getvalue(), nl=False)
    else:
        _table(columns, rows)
