"""WildLIFT-V command: ``viewpoints``."""

from __future__ import annotations

from pathlib import Path

import click

from wildlift.cli.options import store_option


@click.command()
@store_option
@click.argument("video_id")
@click.option("--report", "report_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Also draw the pictures (PNG and PDF) and an index.html into this folder.")
@click.option("--threshold", type=float,
              help="A face is visible when n . v_hat exceeds this  [default: 0.1].")
@click.option("--grid", type=int, help="Occlusion rays per face side  [default: 8].")
@click.option("--min-separation", type=int,
              help="Least frames between two exemplars of one face  [default: 10].")
@click.option("--exemplars", type=int, help="Exemplars kept per face  [default: 5].")
@click.option("--area-reference", type=float,
              help="Share of the image at which the area term reaches 1  [default: 0.02].")
@click.option("--set", "overrides", multiple=True, metavar="grades.FIELD=JSON",
              help="Override a grade threshold, e.g. grades.covered_q=0.6 or "
                   "'grades.frame_q=[0.7,0.5,0.3]'. Repeatable.")
def viewpoints(store_path: Path, video_id: str, report_dir: Path | None, threshold, grid,
               min_separation, exemplars, area_reference, overrides) -> None:
    """Score which faces of every animal the flight saw, how well and how occluded; fill
    the face_visibility, coverage, face_summary, exemplars, frame_viewpoints and
    viewpoint_suggestions views from the current boxes and face labels.

    Example:

    \b
        wildlift viewpoints --store ./survey DJI_0068 --report ./survey-report
        wildlift query --store ./survey "SELECT track_id, frame FROM face_visibility
            WHERE face = 'left' AND grade = 'A'"
    """
    from wildlift.viewpoint import service

    settings = service.settings_from_options(
        threshold=threshold, grid=grid, min_separation=min_separation, exemplars=exemplars,
        area_reference=area_reference, overrides=overrides)
    run = service.compute_viewpoints(store_path, video_id, settings)
    if run.inbox_segment is not None:
        click.echo(f"the store is busy: the run waits in {run.inbox_segment}")
    grades = ", ".join(f"{t}:{g}" for t, g in sorted(run.grades.items()))
    click.echo(f"{video_id}: viewpoint run {run.run_id}: {run.n_tracks} tracks over "
               f"{run.n_frames} frames; grades {grades or 'none'}")
    if report_dir is not None:
        if run.inbox_segment is not None:
            raise click.ClickException("no report while the run waits in the inbox")
        from wildlift.viewpoint.report import write_report

        index = write_report(store_path, video_id, report_dir)
        click.echo(f"report: {index}")
