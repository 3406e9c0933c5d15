"""``wildlift import ...``: tracks made elsewhere, beside ours."""

from __future__ import annotations

from pathlib import Path

import click

from wildlift.cli import CONTEXT_SETTINGS
from wildlift.cli.options import store_option


@click.group("import", context_settings=CONTEXT_SETTINGS)
def import_group() -> None:
    """Import tracks made in other tools and compare them with ours.

    Example:

    \b
        wildlift import cvat --store ./survey DJI_0068 DJI_0068.xml
    """


@import_group.command()
@store_option
@click.argument("video_id")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--min-iou", type=float, default=0.5, show_default=True,
              help="The least IoU at which one of their boxes is our detection.")
@click.option("--outside", default="auto", show_default=True, metavar="RULE",
              help="auto, cvat or kabr: how outside=\"1\" boxes read. cvat: the track is "
                   "absent from that frame; kabr: a track's last box is a box it saw "
                   "(kabr-tools' detector2cvat); auto: cvat when the file's <meta> has the "
                   "task's labels or mode (CVAT writes them), else kabr.")
def cvat(store_path: Path, video_id: str, file: Path, min_iou: float, outside: str) -> None:
    """Import FILE (CVAT for video 1.1 XML) as their tracks of VIDEO_ID, matched box by box
    to our detections, and print where their tracks and ours disagree, with the edits that
    would fix it.

    Their frames are the video's frame numbers (sampled frames are matched by their
    source_frame). One TracksImported event is appended; our tracks are not changed. The
    matches are in the imported_tracks view, the tracks in track_imports. A file whose
    original_size is not the video's, a frame past the video's end or XML that is not
    CVAT's is refused and nothing is written.

    Example:

    \b
        wildlift import cvat --store ./survey DJI_0068 annotations.xml
        wildlift query --store ./survey "SELECT cvat_track_id, count(*) FROM
            imported_tracks WHERE import_id = (SELECT max(import_id) FROM
            track_imports) GROUP BY ALL"
    """
    from wildlift.interchange.cvat import import_cvat

    report = import_cvat(store_path, video_id, file, min_iou=min_iou, outside=outside)
    for line in report.lines():
        click.echo(line)
