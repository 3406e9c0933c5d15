"""``wildlift telemetry ...``: read drone telemetry (DJI SRT, AirData CSV)."""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
from pathlib import Path

import click

from wildlift.cli import CONTEXT_SETTINGS, WildliftGroup
from wildlift.io.telemetry import CUE_FIELDS, read_telemetry


def _text(value: object) -> object:
    return value.isoformat() if isinstance(value, dt.datetime) else value


@click.group(cls=WildliftGroup, context_settings=CONTEXT_SETTINGS)
def telemetry() -> None:
    """Drone telemetry: DJI SRT sidecars of every known family and AirData flight logs.

    Example:

    \b
        wildlift telemetry parse DJI_0001.SRT > DJI_0001.jsonl
    """


@telemetry.command()
@click.argument("file", type=click.Path(path_type=Path, dir_okay=False, exists=True))
@click.option(
    "--format", "fmt", type=click.Choice(["json", "csv"]), default="json", show_default=True,
    help="json: one JSON object per cue per line; csv: a header, then one row per cue.",
)
def parse(file: Path, fmt: str) -> None:
    """Print every telemetry cue of FILE (an SRT or AirData CSV) on stdout.

    Lines that could not be read go to stderr as `line N: reason`, then a summary line
    `FILE: family, N cues, M skipped`. Times are seconds of video; angles degrees; lengths
    metres; timestamps as the file writes them (DJI SRT: local time; AirData: UTC).

    Example:

    \b
        wildlift telemetry parse DJI_0001.SRT --format csv > DJI_0001.csv
        wildlift telemetry parse "Mar-5th-2023-10-02AM-Flight-Airdata.csv" | head -3
    """
    track = read_telemetry(file)
    if fmt == "json":
        for row in track.rows():
            click.echo(json.dumps({key: _text(value) for key, value in row.items()}))
    else:
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(CUE_FIELDS)
        writer.writerows(["" if v is None else _text(v) for v in row.values()]
                         for row in track.rows())
        click.echo(buffer.getvalue(), nl=False)
    for line, reason in track.skipped:
        click.echo(f"line {line}: {reason}", err=True)
    click.echo(f"{file}: {track.family}, {len(track.cues)} cues, {len(track.skipped)} skipped",
               err=True)
