"""``wildlift sim``: write a synthetic flight with exact ground truth."""

from __future__ import annotations

from pathlib import Path

import click

from wildlift.cli import CONTEXT_SETTINGS
from wildlift.sim import PRESETS, SCENARIOS, SimOptions, reconstruction_preset, simulate
from wildlift.sim.scenarios import DEFAULT_SIZE


def _scenario_lines() -> list[str]:
    rows = [
        (s.name, f"{s.frames} frames @ {s.fps:g} fps", s.description) for s in SCENARIOS.values()
    ]
    name_w, default_w = (max(len(row[i]) for row in rows) for i in (0, 1))
    return [f"{name:<{name_w}}  {default:<{default_w}}  {text}" for name, default, text in rows]


class _Size(click.ParamType):
    name = "WxH"

    def convert(
        self, value: object, param: click.Parameter | None, ctx: click.Context | None
    ) -> tuple[int, int]:
        width, sep, height = str(value).lower().partition("x")
        if not (sep and width.isdigit() and height.isdigit()):
            self.fail(f"{value!r} is not WIDTHxHEIGHT in pixels, e.g. 1280x720", param, ctx)
        return int(width), int(height)


def _list_scenarios(ctx: click.Context, _param: click.Parameter, value: bool) -> None:
    if value:
        click.echo("\n".join(_scenario_lines()))
        ctx.exit()


# The scenario list in the help comes from SCENARIOS, so it cannot go stale.
HELP = """Render a synthetic drone flight over wildlife into OUT_DIR (new or empty).

It writes video.mp4 with its DJI-style video.SRT, the exact ground truth (ground_truth/:
Parquet tables of cameras, animals, masks and detections, plus per-frame depth and instance
maps), the emulated CUT3R reconstruction (cut3r/), the emulated Grounded-SAM-2
segmentation (gsam2/) and scene.json. The same scenario, seed and options give the same
bytes.

Scenarios (with their default frames and fps):

\b
{scenarios}

Example:

\b
    wildlift sim ./flight --scenario zebra-herd --seed 3 --frames 60
    wildlift sim ./small --size 256x144 --no-dense
    wildlift sim ./upper-bound --scenario rhino-solo --reconstruction clean
"""


@click.command(
    context_settings=CONTEXT_SETTINGS,
    help=HELP.format(scenarios="\n".join(f"    {line}" for line in _scenario_lines())),
)
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option(
    "--scenario",
    type=click.Choice(list(SCENARIOS)),
    default="mixed",
    show_default=True,
    help="Which scene to fly.",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@click.option(
    "--frames", type=click.IntRange(min=1), default=None, help="Frames (default: the scenario's)."
)
@click.option(
    "--size",
    type=_Size(),
    default="{}x{}".format(*DEFAULT_SIZE),
    show_default=True,
    help="Image size in pixels.",
)
@click.option("--fps", type=float, default=None, help="Frame rate (default: the scenario's).")
@click.option("--no-dense", is_flag=True, help="Skip the ground-truth depth and instance maps.")
@click.option(
    "--reconstruction",
    "preset",
    type=click.Choice(list(PRESETS)),
    default="realistic",
    show_default=True,
    help="How the emulated CUT3R errs: realistic (after CUT3R's published errors), harsh "
    "(the first emulator's stress test) or clean (no error; the fit's upper bound). The "
    "synthetic backend of `wildlift run` uses the same.",
)
@click.option(
    "--list",
    is_flag=True,
    is_eager=True,
    expose_value=False,
    callback=_list_scenarios,
    help="List the scenarios and exit.",
)
def sim(
    out_dir: Path,
    scenario: str,
    seed: int,
    frames: int | None,
    size: tuple[int, int],
    fps: float | None,
    no_dense: bool,
    preset: str,
) -> None:
    summary = simulate(
        out_dir,
        scenario,
        seed,
        frames=frames,
        size=size,
        fps=fps,
        options=SimOptions(dense=not no_dense, reconstruction=reconstruction_preset(preset)),
    )
    click.echo(summary.line())
