"""``wildlift demo``: the whole of WildLIFT on one simulated flight, in one folder.

It renders a scene (`wildlift.sim.simulate`), runs every stage on it with the synthetic
backends (`wildlift.pipeline.run_video`), draws the viewpoint report, exports KITTI,
Omni3D, the catalog, the map layers and a Rerun recording, prints each animal's bilateral
completeness, answers a few questions in SQL through the store, and prints the commands to
try next. Everything goes under one new or empty folder::

    OUT/flight/                 the rendered flight (video.mp4, video.SRT, ground truth, ...)
    OUT/store/                  the event store
    OUT/report/<video>/         the viewpoint report (index.html, PNG, PDF)
    OUT/kitti/  OUT/omni3d/  OUT/catalog/  OUT/map/  OUT/replay.rrd

`demo` is the Python call (it returns a `DemoResult`); `demo_command` is the click command
``wildlift demo``, plugged into the ``wildlift`` command through the ``wildlift.commands``
entry point (``demo = "exporters.demo:demo_command"``).
"""

from __future__ import annotations

import json
import shlex
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import click

from wildlift.cli import CONTEXT_SETTINGS
from wildlift.errors import USER_ERRORS, InputError
from wildlift.sim import SCENARIOS

DEFAULT_OUT = Path("wildlift-demo")
DEFAULT_SIZE = (512, 288)
SEED = 0


@dataclass(frozen=True)
class DemoQuery:
    title: str
    sql: str
    note: str = ""
    """Printed under the answer."""


LEFT_FLANK_A = DemoQuery(
    "Frames with the left flank at grade A, per track",
    "SELECT track_id, count(*) AS frames FROM face_visibility "
    "WHERE face = 'left' AND grade = 'A' GROUP BY 1 ORDER BY 1")

QUERIES: tuple[DemoQuery, ...] = (
    LEFT_FLANK_A,
    DemoQuery("Tracks and their coverage grade",
              "SELECT c.track_id, t.class, t.n_frames AS frames, c.grade, "
              "round(c.diversity, 2) AS diversity, c.n_covered AS faces_covered, "
              "array_to_string(c.never_seen, ', ') AS never_seen "
              "FROM coverage c JOIN tracklets t USING (video_id, track_id) ORDER BY 1"),
    DemoQuery("Annotation history",
              "SELECT count(*) AS events, count(DISTINCT track_id) AS tracks FROM history",
              "every edit of a box, with its before and after; it fills as people work in "
              "`wildlift annotate` or with `wildlift edit`"),
    DemoQuery("Boxes per source",
              "SELECT source, count(*) AS boxes FROM boxes GROUP BY 1 ORDER BY 1"),
)
"""The questions the demo asks the store, in the order printed; each answer is also in
`DemoResult.answers` under its title."""


@dataclass(frozen=True)
class DemoResult:
    """What a demo wrote and found. ``answers`` maps each `QUERIES` title to its rows
    (dicts, as the store returns them); ``seconds`` is the wall time of each step, in
    the order run."""

    out_dir: Path
    video_id: str
    flight: Path
    store: Path
    report: Path
    """The report's index.html."""
    kitti: Path
    omni3d: Path
    catalog: Path
    map: Path | None
    """The GIS layers' folder; None without geopandas (the ``gis`` extra)."""
    replay: Path
    """The Rerun recording (.rrd)."""
    bilateral: list[Any]
    """Each animal's `wildlift.viewpoint.bilateral.Bilateral`."""
    run: Any
    """The pipeline's `wildlift.pipeline.RunReport`."""
    answers: dict[str, list[dict[str, Any]]]
    next_commands: list[str]
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def total_seconds(self) -> float:
        return sum(self.seconds.values())


T = TypeVar("T")


def _refuse_non_empty(out_dir: Path) -> None:
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise InputError(f"{out_dir}: exists and is not an empty folder; the demo writes "
                         "only into a new or empty one")


def _species(flight: Path) -> list[str]:
    scene = json.loads((flight / "scene.json").read_text(encoding="utf-8"))
    return sorted({a["species"] for a in scene["animals"]})


def cell_text(value: Any) -> str:
    """How an answer's value is printed: None and empty as "-", lists comma-joined."""
    if isinstance(value, list | tuple):
        value = ", ".join(map(str, value))
    if value is None or value == "":
        return "-"
    return str(value)


def answer_table(rows: Sequence[dict[str, Any]]) -> Any:
    """A rich table of one query's rows (columns in the query's order)."""
    from rich.table import Table

    table = Table()
    columns = list(rows[0]) if rows else ["(no rows)"]
    for name in columns:
        first = rows[0][name] if rows else None
        numeric = isinstance(first, int | float) and not isinstance(first, bool)
        table.add_column(name, justify="right" if numeric else "left")
    for row in rows:
        table.add_row(*(cell_text(row[c]) for c in columns))
    return table


def print_answer(console: Any, query: DemoQuery, rows: Sequence[dict[str, Any]]) -> None:
    """The query's title, its answer as a table, and the SQL (to copy)."""
    console.print(f"[bold]{query.title}[/]")
    console.print(answer_table(rows))
    console.print(query.sql, style="dim", markup=False, soft_wrap=True)
    if query.note:
        console.print(query.note, style="dim", markup=False)
    console.print()


def run_queries(store: Path, queries: Sequence[DemoQuery] = QUERIES
                ) -> dict[str, list[dict[str, Any]]]:
    """Each query's rows, read through the store's views."""
    from wildlift.session import as_session

    with as_session(store).reading() as opened:
        return {q.title: opened.query(q.sql).to_pylist() for q in queries}


def next_commands(out_dir: Path, video_id: str) -> list[str]:
    """The commands to try on a demo's output, paths as given."""
    q = shlex.quote
    return [
        f"wildlift annotate --store {q(str(out_dir / 'store'))} {q(video_id)}",
        f"rerun {q(str(out_dir / 'replay.rrd'))}",
        f"cd {q(str(out_dir / 'catalog'))} && duckdb catalog.duckdb -c \"{LEFT_FLANK_A.sql}\"",
        f"wildlift query --store {q(str(out_dir / 'store'))} "
        "\"SELECT * FROM viewpoint_suggestions\"",
        f"qgis {q(str(out_dir / 'map' / 'wildlift.gpkg'))}",
        f"wildlift export wildbook --store {q(str(out_dir / 'store'))} "
        f"{q(str(out_dir / 'wildbook'))}",
        f"python -m webbrowser {q(str(out_dir / 'report' / video_id / 'index.html'))}",
    ]


def demo(out_dir: Path = DEFAULT_OUT, *, scenario: str = "mixed", frames: int | None = None,
         size: tuple[int, int] = DEFAULT_SIZE, console: Any = None) -> DemoResult:
    """Render ``scenario`` (``frames`` frames, the scenario's default if None, at ``size``
    pixels), run it through every stage, the report and every export into ``out_dir`` (a
    new or empty folder; anything else is refused before any work), answer `QUERIES`,
    and print it all to ``console`` (a rich Console; default: standard output)."""
    from rich.console import Console

    from exporters.catalog import export_catalog
    from exporters.gis import export_gis
    from exporters.kitti import export_kitti
    from exporters.omni3d import export_omni3d
    from exporters.replay import replay
    from exporters.source import in_metres, load_export
    from wildlift.pipeline import run_video
    from wildlift.sim import simulate
    from wildlift.viewpoint.bilateral import bilateral
    from wildlift.viewpoint.report import write_report

    out_dir = Path(out_dir)
    if scenario not in SCENARIOS:
        raise InputError(f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}")
    _refuse_non_empty(out_dir)
    console = console or Console(highlight=False)
    seconds: dict[str, float] = {}

    def step(name: str, heading: str | None, work: Callable[[], T]) -> T:
        if heading:
            console.rule(f"[bold]{heading}[/]", align="left")
        started = time.perf_counter()
        value = work()
        seconds[name] = time.perf_counter() - started
        return value

    out_dir.mkdir(parents=True, exist_ok=True)
    flight, store = out_dir / "flight", out_dir / "store"
    video_id = scenario
    sim = step("render", f"1/9 render the {scenario} flight",
               lambda: simulate(flight, scenario, SEED, frames=frames, size=size))
    console.print(sim.line(), markup=False)

    options = {"input_dir": flight, "seed": SEED}
    run = step("pipeline", "2/9 ingest, reconstruct, segment, track, fit, viewpoints",
               lambda: run_video(store, flight / "video.mp4", prompt=_species(flight),
                                 telemetry=flight / "video.SRT", video_id=video_id,
                                 reconstruct="synthetic", reconstruct_options=options,
                                 segment="synthetic", segment_options=options,
                                 progress=True, console=console))
    console.print(run.table())

    report = step("report", "3/9 viewpoint report",
                  lambda: write_report(store, video_id, out_dir / "report" / video_id))
    console.print(f"report: {report}", markup=False)

    def exported(what: str, result: Any, where: Path | None = None) -> None:
        console.print(f"{what}: {result.n_boxes} boxes -> {where or result.out_dir} "
                      f"({len(result.files)} files, {result.n_bytes:,} bytes)", markup=False)

    console.rule("[bold]4/9 KITTI[/]", align="left")
    data, unit = step("read boxes", None, lambda: in_metres(load_export(store), "auto"))
    kitti = step("kitti", None, lambda: export_kitti(data, out_dir / "kitti", store_path=store))
    exported(f"KITTI (in {unit})", kitti)
    omni3d = step("omni3d", "5/9 Omni3D",
                  lambda: export_omni3d(data, out_dir / "omni3d", units=unit))
    exported(f"Omni3D (in {unit})", omni3d)
    catalog = step("catalog", "6/9 catalog (Parquet + DuckDB)",
                   lambda: export_catalog(store, out_dir / "catalog"))
    exported("catalog", catalog)
    layers = step("map", "7/9 map (GeoPackage and GeoParquet)",
                  lambda: _map(export_gis, load_export(store), out_dir / "map", store))
    if layers is None:
        console.print("map: skipped, it needs geopandas: pip install 'wildlift[gis]'",
                      markup=False)
    else:
        console.print(f"map: {layers.n_boxes} boxes and {layers.n_tracks} tracks -> "
                      f"{layers.out_dir} ({len(layers.files)} files, {layers.n_bytes:,} bytes;"
                      f" UTM EPSG:{layers.utm_epsg})", markup=False)
    rrd = out_dir / "replay.rrd"
    recording = step("replay", "8/9 Rerun recording", lambda: replay(store, rrd))
    exported("Rerun recording", recording, rrd)

    answers = step("queries", "9/9 questions to the store", lambda: run_queries(store))
    flanks = bilateral(store, [video_id])
    console.print("[bold]Bilateral completeness (left and right flank at grade A or B, "
                  "what re-identification needs)[/]")
    for b in flanks:
        console.print(f"  {b.line()}", markup=False, soft_wrap=True)
    console.print()
    for query in QUERIES:
        print_answer(console, query, answers[query.title])

    commands = next_commands(out_dir, video_id)
    console.rule("[bold]try next[/]", align="left")
    for command in commands:
        console.print(command, markup=False, soft_wrap=True)
    console.print(_timing_table(seconds))
    return DemoResult(out_dir=out_dir, video_id=video_id, flight=flight, store=store,
                      report=report, kitti=out_dir / "kitti", omni3d=out_dir / "omni3d",
                      catalog=out_dir / "catalog",
                      map=None if layers is None else layers.out_dir, replay=rrd,
                      bilateral=flanks, run=run, answers=answers,
                      next_commands=commands, seconds=seconds)


def _map(export: Callable[..., Any], data: Any, out: Path, store: Path) -> Any:
    """The GIS layers, or None where geopandas (the ``gis`` extra) is not installed."""
    try:
        import geopandas  # noqa: F401
    except ImportError:
        return None
    return export(data, out, store)


def _timing_table(seconds: dict[str, float]) -> Any:
    from rich.table import Table

    table = Table(title="seconds per step", title_justify="left")
    table.add_column("step")
    table.add_column("seconds", justify="right")
    for name, s in seconds.items():
        table.add_row(name, f"{s:.1f}")
    table.add_row("[bold]total[/]", f"[bold]{sum(seconds.values()):.1f}[/]")
    return table


def _size(value: str) -> tuple[int, int]:
    width, sep, height = value.lower().partition("x")
    if not (sep and width.isdigit() and height.isdigit()):
        raise click.BadParameter(f"{value!r} is not WIDTHxHEIGHT in pixels, e.g. 512x288")
    return int(width), int(height)


@click.command("demo", context_settings=CONTEXT_SETTINGS)
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=DEFAULT_OUT,
              show_default=True, help="Where everything goes (a new or empty folder).")
@click.option("--scenario", type=click.Choice(list(SCENARIOS)), default="mixed",
              show_default=True, help="The simulated scene (see `wildlift sim --list`).")
@click.option("--frames", type=click.IntRange(min=2),
              help="Frames to render  [default: the scenario's, 200 for mixed].")
@click.option("--size", "size", default="512x288", show_default=True, metavar="WxH",
              help="Video size in pixels.")
@click.option("--open", "open_tool", is_flag=True,
              help="Then serve the annotation tool on the result (Ctrl-C stops it).")
@click.pass_context
def demo_command(ctx: click.Context, out_dir: Path, scenario: str, frames: int | None,
                 size: str, open_tool: bool) -> None:
    """Try all of WildLIFT on a simulated flight, no footage or models needed: render the
    scene, run every stage (synthetic reconstruction and segmentation), draw the viewpoint
    report, export KITTI, Omni3D, the catalog, the map layers and a Rerun recording, print
    each animal's bilateral completeness, answer a few questions in SQL, and print what to
    try next. About two minutes for the default scene.

    Example:

    \b
        wildlift demo
        wildlift demo --out ./demo --scenario zebra-crossing --frames 60 --open
    """
    try:
        result = demo(out_dir, scenario=scenario, frames=frames, size=_size(size))
    except USER_ERRORS as error:
        raise click.ClickException(str(error)) from None
    if open_tool:
        from wildlift.cli.app_commands import annotate

        ctx.invoke(annotate, store_path=result.store, video_id=result.video_id)

