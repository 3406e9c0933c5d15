"""``wildlift run``: every stage from a video to viewpoint coverage, resumable."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from wildlift.cli.options import store_option
from wildlift.cli.rt_commands import cut3r_options
from wildlift.errors import USER_ERRORS

STAGE_NAMES = ("ingest", "reconstruct", "segment", "track", "fit", "stitch", "viewpoints")
"""`wildlift.pipeline.STAGES`, spelled out so that ``wildlift --help`` imports nothing heavy
(a test keeps the two equal)."""


def _prompt(value: str) -> list[str]:
    return [p.strip() for p in value.replace(".", ",").split(",") if p.strip()]


@click.command()
@store_option
@click.argument("video", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--telemetry", type=click.Path(dir_okay=False, path_type=Path),
              help="DJI SRT or AirData CSV flight log, matched to frames by time.")
@click.option("--prompt", required=True,
              help="Species to look for, comma-separated (e.g. 'zebra, giraffe').")
@click.option("--video-id", help="Name of the video in the store (default: the file name, or "
                                 "the name and the start of its hash when another file has it).")
@click.option("--fps", type=float, help="Frames per second to sample (default: every frame).")
@click.option("--reconstruct", "reconstruct_backend",
              type=click.Choice(["precomputed", "synthetic", "cut3r"]),
              help="Where the reconstruction comes from  [default: from what is given: "
                   "precomputed with --reconstruct-input, cut3r with --checkpoint, synthetic "
                   "for a `wildlift sim` flight].")
@click.option("--reconstruct-input", type=click.Path(file_okay=False, path_type=Path),
              help="precomputed: a CUT3R demo output folder; synthetic: a `wildlift sim` "
                   "folder (default: the video's folder).")
@cut3r_options
@click.option("--segment", "segment_backend",
              type=click.Choice(["precomputed", "synthetic", "grounded-sam2"]),
              help="Where the instance masks come from  [default: from what is given: "
                   "precomputed with --segment-input, grounded-sam2 with --models, synthetic "
                   "for a `wildlift sim` flight].")
@click.option("--segment-input", type=click.Path(file_okay=False, path_type=Path),
              help="precomputed: a folder of Grounded-SAM-2 *_results.json; synthetic: a "
                   "`wildlift sim` folder (default: the video's folder).")
@click.option("--models", type=click.Path(file_okay=False, path_type=Path),
              help="grounded-sam2: folder with grounding-dino/ and sam2/ model folders.")
@click.option("--tile", type=int, help="grounded-sam2: tile size in pixels for small animals.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="synthetic: seed of both emulators.")
@click.option("--force", "force", type=click.Choice(STAGE_NAMES), multiple=True,
              help="Run this stage again as a new run, and every stage after it (repeatable); "
                   "--force ingest also replaces another file under --video-id.")
@click.option("--partial-telemetry", is_flag=True,
              help="Use telemetry that has cues for under 90 % of the frames (refused "
                   "otherwise; frames without a cue are named either way).")
def run(store_path: Path, video: Path, telemetry: Path | None, prompt: str,
        video_id: str | None, fps: float | None, reconstruct_backend: str | None,
        reconstruct_input: Path | None, cut3r_src: Path | None, checkpoint: Path | None,
        trust_checkpoint: bool, segment_backend: str | None, segment_input: Path | None,
        models: Path | None, tile: int | None, seed: int, force: tuple[str, ...],
        partial_telemetry: bool) -> None:
    """Run VIDEO through every stage: ingest, reconstruct, segment, track, fit, stitch and
    viewpoints. A stage whose latest run had the same inputs and settings is skipped;
    a stage that runs makes every stage after it run. Prints a summary table and, last,
    the video id.

    Example:

    \b
        wildlift sim ./flight --scenario zebra-crossing --frames 60
        wildlift run --store ./survey ./flight/video.mp4 --telemetry ./flight/video.SRT \\
            --prompt zebra
        wildlift run --store ./survey ./flight/video.mp4 --prompt zebra --force fit
    """
    from rich.console import Console

    from wildlift.pipeline import run_video

    for backend, value, option in ((reconstruct_backend, reconstruct_input,
                                    "--reconstruct-input"),
                                   (segment_backend, segment_input, "--segment-input")):
        if backend == "precomputed" and value is None:
            raise click.UsageError(f"the precomputed backend needs {option}")
    out = Console(width=200 if not sys.stdout.isatty() else None)
    try:
        report = run_video(
            store_path, video, prompt=_prompt(prompt), telemetry=telemetry, video_id=video_id,
            fps=fps, reconstruct=reconstruct_backend,
            reconstruct_options={"input_dir": reconstruct_input, "cut3r_src": cut3r_src,
                                 "checkpoint": checkpoint, "seed": seed,
                                 "trust_checkpoint": trust_checkpoint},
            segment=segment_backend,
            segment_options={"input_dir": segment_input, "models": models, "tile": tile,
                             "seed": seed},
            force=force, progress=True, console=Console(stderr=True),
            partial_telemetry=partial_telemetry)
    except USER_ERRORS as error:
        raise click.ClickException(str(error)) from None
    out.print(report.table())
    for warning in report.warnings:
        click.echo(f"warning: {warning}", err=True)
    click.echo(report.video_id)
