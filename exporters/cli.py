"""``wildlift export FORMAT`` and ``wildlift replay``, plugged into the ``wildlift`` command
through the ``wildlift.commands`` entry point (``wildlift`` itself never imports this
package: the layers point ``exporters -> wildlift``)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import click

from wildlift.cli import CONTEXT_SETTINGS
from wildlift.cli.options import store_option

_out = click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path))
_videos = click.option("--video", "videos", multiple=True, metavar="VIDEO_ID",
                       help="Export only this video (repeatable; default: all).")
_where = click.option("--where", help="SQL predicate on boxes (b) and face_visibility (fv): "
                                      "a box is exported when any of its face rows matches.")
_reviewed = click.option("--only-reviewed", is_flag=True,
                         help="Only boxes a person accepted or set.")


def _selection(command):
    """The options every export takes: the store, the output folder, and which boxes."""
    for option in (_reviewed, _where, _videos, _out, store_option):
        command = option(command)
    return command
# Checked by the exporter rather than click.Choice, so a bad value is one line like every
# other refused export.
_unlabelled = click.option(
    "--unlabelled", default="ignore", show_default=True, metavar="POLICY",
    help="ignore or skip-frame: what to do with the animals of an exported frame that are "
         "not exported (boxes the selection left out, detections without a box; never "
         "rejected boxes): mark them as regions to ignore (KITTI DontCare, Omni3D valid3D "
         "false and iscrowd 1), or leave such frames out.")


_units = click.option(
    "--units", default="auto", show_default=True, metavar="UNITS",
    help="metres, reconstruction or auto: lengths in metres from each video's telemetry "
         "scale (`wildlift fit` measures it from the SRT's altitude), or in the "
         "reconstruction's own units; auto is metres when every exported video has a "
         "scale, else reconstruction units.")


def _select(store_path: Path, videos, where, only_reviewed):
    """The boxes to export; none is refused (an empty training set looks like a finished
    one), saying which option left nothing."""
    from exporters.source import load_export
    from wildlift.errors import ExportError

    data = load_export(store_path, videos, where=where, only_reviewed=only_reviewed)
    if not data.n_boxes:
        why = ("--only-reviewed keeps the boxes a person accepted or set, and none is"
               if only_reviewed and where is None else
               "no box matches the selection" if where is not None or only_reviewed else
               "the store has no boxes; run `wildlift fit` (or `wildlift run`) first")
        raise ExportError(f"nothing to export: {why}; nothing was written")
    return data


def _report(result, note: str = "", *, notes: Sequence[str] = ()) -> None:
    """The summary line, then ``notes``: a line for each exported video whose viewpoint
    views (the occlusion, the coverage, the face rows of --where) are older than its boxes."""
    click.echo(f"{result.n_boxes} boxes from {result.n_videos} videos -> {result.out_dir} "
               f"({len(result.files)} files, {result.n_bytes:,} bytes){note}")
    for line in notes:
        click.echo(f"note: {line}", err=True)


def _viewpoint_notes(store_path: Path, videos) -> list[str]:
    """The notes of an export that reads the views itself (the catalog, the replay)."""
    from wildlift.service import viewpoint_notes

    return viewpoint_notes(store_path, videos)


def _unlabelled_note(result, unlabelled: str, regions: str) -> str:
    """What a training export did with the animals it does not export (never boxes)."""
    if unlabelled == "skip-frame":
        return (f"; {result.n_skipped_frames} frames left out for animals not exported "
                "(--unlabelled skip-frame)")
    return f"; {result.n_ignored} {regions} for animals not exported"


@click.group(context_settings=CONTEXT_SETTINGS)
def export() -> None:
    """Export the boxes and views as training data or queryable catalogs.

    Example:

    \b
        wildlift export kitti --store ./survey ./kitti --only-reviewed
        wildlift export catalog --store ./survey ./catalog
    """


@export.command()
@_selection
@_unlabelled
@_units
@click.option("--velodyne", is_flag=True,
              help="Also write each frame's reconstructed points (velodyne/*.bin, camera "
                   "frame) for point-cloud detectors.")
def kitti(store_path: Path, out_dir: Path, videos, where, only_reviewed, unlabelled, units,
          velodyne) -> None:
    """KITTI 3D object layout: training/{image_2,label_2,calib}, one sample per frame.

    The pitched drone camera goes into R0_rect (a gravity-aligned rectified camera), so
    upright boxes keep their heading; box roll and pitch are what KITTI cannot hold.

    Example:

    \b
        wildlift export kitti --store ./survey ./kitti --where "b.source <> 'auto'"
    """
    from exporters.kitti import export_kitti
    from exporters.source import in_metres, units_policy, unlabelled_policy

    unlabelled_policy(unlabelled)
    units_policy(units)
    data, unit = in_metres(_select(store_path, videos, where, only_reviewed), units)
    result = export_kitti(data, out_dir, store_path=store_path, velodyne=velodyne,
                          unlabelled=unlabelled)
    _report(result, _unlabelled_note(result, unlabelled, "DontCare regions") + f"; in {unit}",
            notes=data.notes)
    click.echo(f"skipped {result.n_behind} boxes behind the camera and {result.n_outside} "
               f"outside the image; largest box tilt KITTI cannot hold: "
               f"{result.max_tilt_deg:.2f} degrees")


@export.command()
@_selection
@_unlabelled
@_units
@click.option("--split", default="train", show_default=True, help="Split name in the file.")
def omni3d(store_path: Path, out_dir: Path, videos, where, only_reviewed, unlabelled, units,
           split) -> None:
    """Omni3D ("COCO-3D") JSON with the full 3D rotation, and the frames as images.

    Example:

    \b
        wildlift export omni3d --store ./survey ./omni3d --only-reviewed --split val
    """
    from exporters.omni3d import export_omni3d
    from exporters.source import in_metres, units_policy, unlabelled_policy

    unlabelled_policy(unlabelled)
    units_policy(units)
    data, unit = in_metres(_select(store_path, videos, where, only_reviewed), units)
    result = export_omni3d(data, out_dir, split=split, unlabelled=unlabelled, units=unit)
    _report(result, _unlabelled_note(result, unlabelled, "ignore regions") + f"; in {unit}",
            notes=data.notes)


@export.command()
@_selection
def catalog(store_path: Path, out_dir: Path, videos, where, only_reviewed) -> None:
    """Every view as Parquet (by video), a DuckDB file of views over them, catalog.json.

    With --where or --only-reviewed only the selected boxes' rows are kept (their faces,
    labels, viewpoints and history; their tracks' summaries; their frames and all those
    frames' detections), and catalog.json and the catalog_selection view say so.

    Example:

    \b
        wildlift export catalog --store ./survey ./catalog
        cd ./catalog && duckdb catalog.duckdb -c "select video_id, track_id, frame
            from face_visibility where face = 'left' and grade = 'A'"
        wildlift export catalog --store ./survey ./left-a \\
            --where "fv.face = 'left' AND fv.grade = 'A'"
    """
    from exporters.catalog import export_catalog

    result = export_catalog(store_path, out_dir, videos=videos, where=where,
                            only_reviewed=only_reviewed)
    _report(result, "; only the selected boxes' rows (see selection in catalog.json)"
            if where is not None or only_reviewed else "",
            notes=_viewpoint_notes(store_path, videos))


@export.command("csv")
@_selection
@click.option("--reference", metavar="SPECIES=METRES",
              help="Scale each video to metres by a species' body length (the median box "
                   "length of that class), e.g. zebra=2.5, instead of the scale its "
                   "telemetry gave (the default, where there is one).")
def csv_(store_path: Path, out_dir: Path, videos, where, only_reviewed, reference) -> None:
    """Trajectories per frame and track (centre, box, heading, speed) and a coverage
    summary per track, as plain CSV.

    Example:

    \b
        wildlift export csv --store ./survey ./tables --reference zebra=2.5
    """
    from exporters.source import metres_per_unit
    from exporters.tables import export_csv

    data = _select(store_path, videos, where, only_reviewed)
    _report(export_csv(data, out_dir, metres_per_unit=metres_per_unit(data, reference),
                       coverage_store=store_path), notes=data.notes)


@export.command()
@_selection
def mot(store_path: Path, out_dir: Path, videos, where, only_reviewed) -> None:
    """MOTChallenge text of the 2D tracks (mask boxes), one file per video.

    Example:

    \b
        wildlift export mot --store ./survey ./mot
    """
    from exporters.tables import export_mot

    data = _select(store_path, videos, where, only_reviewed)
    # MOT rows read no viewpoint view, unless --where selects by face rows.
    _report(export_mot(data, out_dir), notes=data.notes if where else ())


@export.command()
@_selection
def cvat(store_path: Path, out_dir: Path, videos, where, only_reviewed) -> None:
    """CVAT for video 1.1 XML of the 2D tracks (mask boxes), one file per video, for a
    CVAT task made from the whole video.

    Frames are the video's frame numbers (each sampled frame's source_frame); every mask
    box is a keyframe, a gap or a track's end an outside box; the boxes a person set carry
    the attribute manual=true.

    Example:

    \b
        wildlift export cvat --store ./survey ./cvat --video DJI_0068
    """
    from exporters.cvat import export_cvat

    data = _select(store_path, videos, where, only_reviewed)
    _report(export_cvat(data, out_dir), notes=data.notes if where else ())


@export.command()
@_selection
def gis(store_path: Path, out_dir: Path, videos, where, only_reviewed) -> None:
    """Map layers: every box's ground position (WGS84, and the flight's UTM zone) as
    points, each track as a line and the drone's path, as a GeoPackage (wildlift.gpkg,
    opens in QGIS) and GeoParquet, with species, coverage grade and viewpoint.

    Needs a video's GPS and gimbal angles (ingest with --telemetry) and the metric scale
    its fit measured from them; other videos are left out and named.

    Example:

    \b
        wildlift export gis --store ./survey ./map
        qgis ./map/wildlift.gpkg
    """
    from exporters.gis import export_gis

    data = _select(store_path, videos, where, only_reviewed)
    result = export_gis(data, out_dir, store_path)
    click.echo(f"{result.n_boxes} boxes and {result.n_tracks} tracks from {result.n_videos} "
               f"videos -> {result.out_dir} ({len(result.files)} files, {result.n_bytes:,} "
               f"bytes); UTM EPSG:{result.utm_epsg}")
    if result.n_unplaced:
        click.echo(f"note: {result.n_unplaced} boxes on frames without GPS or gimbal angles "
                   "were left out", err=True)
    for video_id, why in result.left_out.items():
        click.echo(f"note: {video_id} left out: {why}", err=True)
    for line in data.notes:
        click.echo(f"note: {line}", err=True)


@export.command()
@_selection
@click.option("--per-face", type=int, default=1, show_default=True,
              help="Exemplar crops of each face per animal (the best first).")
@click.option("--taxon", "taxa", multiple=True, metavar='SPECIES="Genus epithet"',
              help='The scientific name Wildbook knows a species by, e.g. zebra="Equus '
                   'grevyi" (repeatable; common names of the simulator\'s species have '
                   "defaults, printed).")
@click.option("--location-id", help="Wildbook's locationID of the survey site.")
@click.option("--date", help="The encounters' date where the telemetry has no clock "
                             "(2024-01-31 or 2024-01-31T14:05).")
def wildbook(store_path: Path, out_dir: Path, videos, where, only_reviewed, per_face, taxa,
             location_id, date) -> None:
    """A Wildbook bulk import: per animal (track) an encounter with its exemplar crops per
    viewpoint (Wildbook viewpoint, quality), and the bilateral completeness of each animal
    (left and right flank at grade A or B, or where to fly for the missing side).

    Upload wildbook_import.csv with the files in media/ on Wildbook's Bulk Import page.

    Example:

    \b
        wildlift export wildbook --store ./survey ./wildbook --taxon zebra="Equus grevyi" \\
            --location-id Mpala
    """
    from exporters.wildbook import export_wildbook, parse_date, parse_taxa

    chosen, when = parse_taxa(taxa), parse_date(date)
    data = _select(store_path, videos, where, only_reviewed)
    result = export_wildbook(data, out_dir, store_path, per_face=per_face, taxa=chosen,
                             location_id=location_id, date=when)
    click.echo(f"{result.n_encounters} encounters with {result.n_media} crops from "
               f"{len(result.positions)} videos -> {result.out_dir} ({len(result.files)} "
               f"files, {result.n_bytes:,} bytes)")
    for species, (genus, epithet) in result.taxa.items():
        if species not in chosen:
            click.echo(f"note: {species} written as {genus} {epithet} (--taxon to change)",
                       err=True)
    for video_id, source in result.positions.items():
        if source != "animal":
            click.echo(f"note: {video_id}: positions are "
                       f"{'the drone' + chr(39) + 's GPS' if source == 'drone' else 'unknown'}"
                       " (the map needs GPS, gimbal angles and a metric scale)", err=True)
    if result.n_without_exemplars:
        click.echo(f"note: {result.n_without_exemplars} tracks have no exemplar among the "
                   "exported frames and are not in the sheet", err=True)
    if not location_id:
        click.echo("note: no --location-id: fill Encounter.locationID before the import",
                   err=True)
    complete = sum(b.complete for b in result.bilateral)
    among = " in the exported frames" if where is not None or only_reviewed else ""
    click.echo(f"bilateral: {complete} of {len(result.bilateral)} animals have both flanks "
               f"at grade A or B{among}")
    for b in result.bilateral:
        click.echo(f"  {b.video_id} {b.line()}")
    for line in data.notes:
        click.echo(f"note: {line}", err=True)


@click.command(context_settings=CONTEXT_SETTINGS)
@store_option
@click.argument("out_rrd", type=click.Path(dir_okay=False, path_type=Path))
@_videos
@click.option("--max-points", type=int, default=20_000, show_default=True,
              help="Points of each frame's cloud kept in the recording.")
@click.option("--trail", type=int, default=300, show_default=True,
              help="Frames of each track's path drawn behind it (0: all of it so far).")
def replay(store_path: Path, out_rrd: Path, videos, max_points, trail) -> None:
    """A Rerun recording of the survey: frames, masks, cameras, points, boxes, tracks,
    face quality, and the annotation history on its own timeline.

    Example:

    \b
        wildlift replay --store ./survey survey.rrd --video DJI_0068
        rerun survey.rrd
    """
    from exporters.replay import replay as record

    _report(record(store_path, out_rrd, videos=videos, max_points=max_points, trail=trail),
            notes=_viewpoint_notes(store_path, videos))
