"""``wildlift batch``: every video of a CSV manifest into one store, in parallel."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from wildlift.cli.options import store_option
from wildlift.errors import USER_ERRORS


@click.command()
@store_option
@click.argument("manifest", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local",
              show_default=True,
              help="local: a pool of worker processes; ray: Ray tasks on a local Ray "
                   "(a GPU per row whose backend is a model).")
@click.option("--workers", type=click.IntRange(min=1), default=2, show_default=True,
              help="Videos processed at once.")
def batch(store_path: Path, manifest: Path, engine: str, workers: int) -> None:
    """Run every video of MANIFEST (CSV with a header) through every stage into the
    store, several at once. Columns: path and prompt (species, separated by ',' or ';'),
    optional telemetry, video_id, fps, reconstruct, reconstruct_input, segment,
    segment_input, seed (and cut3r_src, checkpoint, models, tile for the model backends).
    Relative paths are read from the manifest's folder. A failing video is reported and
    the others go on; the exit status is 1 if any failed. Running the manifest again
    resumes: videos already done are skipped stage by stage, as with `wildlift run`.

    Example:

    \b
        wildlift sim ./flights/a --scenario zebra-crossing --seed 0
        wildlift sim ./flights/b --scenario zebra-herd --seed 1
        printf 'path,telemetry,prompt,video_id\\n' > survey.csv
        printf 'a/video.mp4,a/video.SRT,zebra,a\\n' >> survey.csv
        printf 'b/video.mp4,b/video.SRT,zebra;giraffe,b\\n' >> survey.csv
        mv survey.csv ./flights/
        wildlift batch --store ./survey ./flights/survey.csv --workers 2
    """
    from rich.console import Console

    from wildlift.batch import run_batch

    try:
        report = run_batch(manifest, store_path, engine=engine, workers=workers)
    except USER_ERRORS as error:
        raise click.ClickException(str(error)) from None
    Console(width=200 if not sys.stdout.isatty() else None).print(report.table())
    if report.failed:
        sys.exit(1)
