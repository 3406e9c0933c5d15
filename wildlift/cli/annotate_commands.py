"""WildLIFT-A commands: ``fit``, ``edit ...`` and ``history``."""

from __future__ import annotations

from pathlib import Path

import click

from wildlift.cli import CONTEXT_SETTINGS, without_pandas
from wildlift.cli.options import store_option


def _numbers(count: int):
    def convert(_ctx: click.Context, param: click.Parameter, value: str | None):
        if value is None:
            return None
        try:
            numbers = [float(v) for v in value.split(",")]
        except ValueError:
            raise click.BadParameter(f"{value!r} is not {count} comma-separated numbers",
                                     param=param) from None
        if len(numbers) != count:
            raise click.BadParameter(f"{value!r} has {len(numbers)} numbers, not {count}",
                                     param=param)
        return numbers
    return convert


_version = click.option("--expected-version", type=int,
                        help="The track stream's version you saw; a newer one refuses the "
                             "edit (default: whatever it is now).")


def _done(result, also: str = "") -> None:
    holder = f"process {result.held_by}, which holds the store"
    if result.pending is not None:
        click.echo(f"{result.stream_id}: queued for {holder} ({result.pending}); it applies "
                   f"it at version {result.version} unless the track changes first (or "
                   f"`wildlift store ingest` does, once that process has stopped){also}")
    elif result.held_by is not None:
        click.echo(f"{result.stream_id}: now at version {result.version} (applied by "
                   f"{holder}){also}")
    else:
        click.echo(f"{result.stream_id}: now at version {result.version}{also}")


@click.command()
@store_option
@click.argument("video_id")
@click.option("--depth-median", type=int, default=5, show_default=True,
              help="Window (odd pixels, 0 = off) of the median that takes depth noise off "
                   "each mask before the fit.")
@click.option("--option", "options", multiple=True, metavar="NAME=VALUE",
              help="A fit option (repeatable), e.g. amodal=false or turn_deg=5; "
                   "docs/fitting.md lists them. Default: every option's default.")
def fit(store_path: Path, video_id: str, depth_median: int, options: tuple[str, ...]) -> None:
    """Fit an oriented 3D box to every track of VIDEO_ID from all of its frames: the
    vertical from the gimbal telemetry when there is some, one size per track, the
    centre behind the visible surface, the yaw chosen over the whole track, the heading
    from the track's motion, and a confidence per box (boxes.confidence).

    Example:

    \b
        wildlift fit --store ./survey DJI_0068
        wildlift fit --store ./survey DJI_0068 --option amodal=false
        wildlift query --store ./survey "SELECT frame, confidence FROM boxes ORDER BY 2 LIMIT 5"
    """
    from wildlift.annotate import service
    from wildlift.annotate.track_fit import FitSettings

    fit = FitSettings.parse(options)
    r = service.fit_video(store_path, video_id, fit=fit, depth_median=depth_median)
    click.echo(f"{r.video_id}: fit run {r.run_id}: {r.n_boxes} boxes on {r.n_tracks} tracks, "
               f"{r.n_skipped} clusters skipped, vertical from {r.up}")
    if r.scale is None:
        click.echo("scale: unknown (no telemetry altitude to measure it against)")
    else:
        click.echo(f"scale: {r.scale.metres_per_unit:.4g} m per reconstruction unit "
                   f"(frames agree to {100 * r.scale.spread:.1f} %, {r.scale.n_frames} frames; "
                   "from the telemetry's altitude)")
    for warning in r.warnings:
        click.echo(f"warning: {warning}", err=True)


@click.command()
@store_option
@click.argument("video_id")
@click.option("--max-gap", type=click.IntRange(min=1), default=300, show_default=True,
              help="Most sampled frames between a track's end and the start of the track "
                   "it continues into.")
@click.option("--speed", type=click.FloatRange(min=0.0), default=1.0, show_default=True,
              help="Body lengths per second a hidden animal may have walked.")
@click.option("--tolerance", type=click.FloatRange(min=0.0), default=1.0, show_default=True,
              help="Body lengths a link may be off beyond that walk.")
@click.option("--appearance-weight", type=click.FloatRange(min=0.0), default=2.0,
              show_default=True,
              help="How much a change of colour across the gap counts against a link, per "
                   "typical difference between two animals of this video; 0 ignores it.")
@click.option("--group/--no-group", default=False, show_default=True,
              help="Look for a displacement that several animals leaving and coming back "
                   "together share (a herd whose reconstruction moved while out of view).")
@click.option("--dry-run", is_flag=True, help="Print the links; append nothing.")
def stitch(store_path: Path, video_id: str, max_gap: int, speed: float, tolerance: float,
           appearance_weight: float, group: bool, dry_run: bool) -> None:
    """Link the fitted tracks of VIDEO_ID across gaps (one animal hidden, out of view or
    missed for a while): each link merges the later track into the earlier, with the
    evidence in the history (`wildlift history`); `wildlift edit undo` on the kept track
    takes out the links this made into it. `wildlift run` does this after the fit.

    Example:

    \b
        wildlift stitch --store ./survey DJI_0068 --dry-run
        wildlift stitch --store ./survey DJI_0068 --max-gap 600
        wildlift history --store ./survey --video DJI_0068
    """
    from wildlift.annotate.stitching import stitch_video
    from wildlift.rt.stitch import StitchConfig

    config = StitchConfig(max_gap=max_gap, speed=speed, tolerance=tolerance,
                          appearance_weight=appearance_weight, group=group)
    r = stitch_video(store_path, video_id, config, dry_run=dry_run)
    for link in r.links:
        e = link.evidence
        shared = f", shared by {e['shared_by']}" if e["shared_by"] else ""
        looks = ("" if e["appearance_change"] is None
                 else f", appearance change {e['appearance_change']:.2f}")
        click.echo(f"track {link.merged} continues track {link.kept}: gap {e['gap_frames']} "
                   f"frames, {e['residual_lengths']:.2f} of {e['allowed_lengths']:.2f} body "
                   f"lengths allowed{shared}{looks}")
    for warning in r.warnings:
        click.echo(f"warning: {warning}", err=True)
    if dry_run:
        click.echo(f"{r.video_id}: would link {len(r.links)} pairs among {r.n_tracks} tracks")
        return
    where = (f"; the store is held by process {r.held_by}, so the events wait in "
             f"{r.segment}" if r.segment else "")
    click.echo(f"{r.video_id}: stitch run {r.run_id}: linked {len(r.links)} pairs among "
               f"{r.n_tracks} tracks{where}")


@click.group(context_settings=CONTEXT_SETTINGS)
def edit() -> None:
    """Refine boxes: every edit is an event on the track's stream.

    Example:

    \b
        wildlift edit set-box --store ./survey DJI_0068 3 120 --center 1.2,0.4,-8.1
        wildlift edit keyframe --store ./survey DJI_0068 3 120 --mode full
    """
    without_pandas()


@edit.command("set-box")
@store_option
@click.argument("video_id")
@click.argument("track_id", type=int)
@click.argument("frame", type=int)
@click.option("--center", callback=_numbers(3), help="x,y,z in reconstruction units.")
@click.option("--dims", callback=_numbers(3), help="l,w,h along the box's x, y, z.")
@click.option("--quat", callback=_numbers(4), help="w,x,y,z rotation, box to world.")
@click.option("--this-frame-only", is_flag=True,
              help="New --dims for this frame's box alone (default: one animal, one size: "
                   "every box of the track takes them).")
@_version
def set_box(store_path: Path, video_id: str, track_id: int, frame: int, center, dims, quat,
            this_frame_only: bool, expected_version: int | None) -> None:
    """Set the box of TRACK_ID at FRAME (any of centre, dims, rotation). New dims apply to
    the whole track unless --this-frame-only.

    Example:

    \b
        wildlift edit set-box --store ./survey DJI_0068 3 120 --dims 2.4,0.6,1.4
    """
    from wildlift.annotate import service

    _done(service.set_box(store_path, video_id, track_id, frame, center=center, dims=dims,
                          quat=quat, expected_version=expected_version,
                          track_wide=not this_frame_only))


@edit.command()
@store_option
@click.argument("video_id")
@click.argument("track_id", type=int)
@click.argument("frame", type=int)
@click.option("--mode", type=click.Choice(["full", "semantic"]), default="full",
              show_default=True, help="full: geometry and labels; semantic: labels only.")
@click.option("--unset", is_flag=True, help="Make FRAME an ordinary frame again.")
@_version
def keyframe(store_path: Path, video_id: str, track_id: int, frame: int, mode: str,
             unset: bool, expected_version: int | None) -> None:
    """Mark FRAME of TRACK_ID as a keyframe (frames between two full keyframes follow them).

    Example:

    \b
        wildlift edit keyframe --store ./survey DJI_0068 3 120 --mode full
    """
    from wildlift.annotate import service

    _done(service.keyframe(store_path, video_id, track_id, frame, "none" if unset else mode,
                           expected_version=expected_version))


_axis = click.Choice(["+x", "-x", "+y", "-y", "+z", "-z"])


@edit.command()
@store_option
@click.argument("video_id")
@click.argument("track_id", type=int)
@click.argument("frame", type=int)
@click.option("--front", type=_axis, required=True, help="The box axis the animal faces.")
@click.option("--top", type=_axis, required=True, help="The box axis out of its back.")
@click.option("--left", type=_axis, required=True, help="The box axis out of its left flank.")
@_version
def faces(store_path: Path, video_id: str, track_id: int, frame: int, front: str, top: str,
          left: str, expected_version: int | None) -> None:
    """Label the front, top and left faces of FRAME's box (back, bottom, right follow).

    Example:

    \b
        wildlift edit faces --store ./survey DJI_0068 3 120 --front -x --top +z --left -y
    """
    from wildlift.annotate import service

    _done(service.label_faces(store_path, video_id, track_id, frame, front=front, top=top,
                              left=left, expected_version=expected_version))


@edit.command("snap-ground")
@store_option
@click.argument("video_id")
@click.argument("track_id", type=int)
@click.argument("frame", type=int)
@click.option("--method", type=click.Choice(["ransac", "percentile", "track"]), default="ransac",
              show_default=True, help="ransac: a plane through nearby points; percentile: "
              "their low percentile; track: the animal's own lowest points.")
@_version
def snap_ground(store_path: Path, video_id: str, track_id: int, frame: int, method: str,
                expected_version: int | None) -> None:
    """Stand the box of TRACK_ID at FRAME on the ground (orientation and dims kept).

    Example:

    \b
        wildlift edit snap-ground --store ./survey DJI_0068 3 120 --method percentile
    """
    from wildlift.annotate import service

    _done(service.snap_ground(store_path, video_id, track_id, frame, method,
                              expected_version=expected_version))


@edit.command()
@store_option
@click.argument("video_id")
@click.argument("track_id", type=int)
@click.argument("frame", type=int)
@click.option("--species", help="Whose proportions (default: the track's class).")
@_version
def proportions(store_path: Path, video_id: str, track_id: int, frame: int,
                species: str | None, expected_version: int | None) -> None:
    """Give the box of TRACK_ID at FRAME the species' length : width : height ratios.

    Example:

    \b
        wildlift edit proportions --store ./survey DJI_0068 3 120 --species zebra
    """
    from wildlift.annotate import service

    _done(service.proportions(store_path, video_id, track_id, frame, species=species,
                              expected_version=expected_version))


@edit.command()
@store_option
@click.argument("video_id")
@click.argument("track_id", type=int)
@click.argument("frame", type=int)
@click.option("--from", "direction", type=click.Choice(["prev", "next"]), required=True,
              help="Copy from the previous or the next frame that has a box.")
@_version
def copy(store_path: Path, video_id: str, track_id: int, frame: int, direction: str,
         expected_version: int | None) -> None:
    """Copy a neighbouring frame's box onto FRAME of TRACK_ID.

    Example:

    \b
        wildlift edit copy --store ./survey DJI_0068 3 121 --from prev
    """
    from wildlift.annotate import service

    _done(service.copy_box(store_path, video_id, track_id, frame, direction,
                           expected_version=expected_version))


@edit.command()
@store_option
@click.argument("video_id")
@click.argument("track_id", type=int)
@click.option("--from-frame", type=int, required=True, help="The frame whose box to spread.")
@_version
def propagate(store_path: Path, video_id: str, track_id: int, from_frame: int,
              expected_version: int | None) -> None:
    """Give every frame of TRACK_ID the dims and orientation of one frame's box, keeping
    each frame's centre.

    Example:

    \b
        wildlift edit propagate --store ./survey DJI_0068 3 --from-frame 120
    """
    from wildlift.annotate import service

    _done(service.propagate(store_path, video_id, track_id, from_frame,
                            expected_version=expected_version))


@edit.command()
@store_option
@click.argument("video_id")
@click.argument("track_a", type=int)
@click.argument("track_b", type=int)
@click.option("--prefer", type=int, metavar="TRACK",
              help="Where both tracks have a box, this track's box joins the merged track "
                   "(the other box stays on TRACK_B). Without it such frames refuse the "
                   "merge, unless one of the two boxes there is rejected.")
@_version
def merge(store_path: Path, video_id: str, track_a: int, track_b: int, prefer: int | None,
          expected_version: int | None) -> None:
    """Join TRACK_B into TRACK_A: they are one animal (the version is TRACK_A's).

    Two boxes in one frame are two animals, so a merge never drops one: frames where both
    tracks have a box are named and the merge refused, unless you reject the wrong boxes
    first or say with --prefer whose box joins (the other then stays on TRACK_B).

    Example:

    \b
        wildlift edit merge --store ./survey DJI_0068 3 7
        wildlift edit merge --store ./survey DJI_0068 3 7 --prefer 7
    """
    from wildlift.annotate import service

    _done(service.merge(store_path, video_id, track_a, track_b, prefer=prefer,
                        expected_version=expected_version))


@edit.command()
@store_option
@click.argument("video_id")
@click.argument("track_id", type=int)
@click.argument("frame", type=int)
@_version
def split(store_path: Path, video_id: str, track_id: int, frame: int,
          expected_version: int | None) -> None:
    """From FRAME on, TRACK_ID is another animal with a new track id (printed; it keeps
    the class of TRACK_ID).

    Example:

    \b
        wildlift edit split --store ./survey DJI_0068 3 140
    """
    from wildlift.annotate import service

    result = service.split(store_path, video_id, track_id, frame,
                           expected_version=expected_version)
    _done(result, f"; frames {frame} on are track {result.new_track_id}")


@edit.command()
@store_option
@click.argument("video_id")
@click.argument("track_id", type=int)
@_version
def undo(store_path: Path, video_id: str, track_id: int, expected_version: int | None) -> None:
    """Undo the last edit of TRACK_ID (the events one edit command appended to its stream)
    with compensating events: the history keeps both. Merges, splits and a box made where
    there was none are refused, with the reason.

    Example:

    \b
        wildlift edit undo --store ./survey DJI_0068 3
        wildlift history --store ./survey DJI_0068 --track 3
    """
    from wildlift.annotate import service

    _done(service.undo(store_path, video_id, track_id, expected_version=expected_version))


def _review_command(verdict: str, help_text: str):
    @store_option
    @click.argument("video_id")
    @click.argument("track_id", type=int)
    @click.argument("frame", type=int)
    @_version
    def command(store_path: Path, video_id: str, track_id: int, frame: int,
                expected_version: int | None) -> None:
        from wildlift.annotate import service

        _done(service.review(store_path, video_id, track_id, frame, verdict,
                             expected_version=expected_version))

    command.__doc__ = help_text
    return command


edit.command("accept")(_review_command("accepted", """Accept the box of TRACK_ID at FRAME
    as it is (reviewed, unchanged).

    Example:

    \b
        wildlift edit accept --store ./survey DJI_0068 3 120
    """))
edit.command("reject")(_review_command("rejected", """Reject the box of TRACK_ID at FRAME:
    it is not an animal.

    Example:

    \b
        wildlift edit reject --store ./survey DJI_0068 3 120
    """))


@click.command()
@store_option
@click.option("--video", "video_id", help="Only this video.")
@click.option("--track", "track_id", type=int, help="Only this track.")
@click.option("--frame", type=int, help="Only this frame.")
@click.option("--as-of", help="A global position or an ISO time: the history up to then.")
def history(store_path: Path, video_id: str | None, track_id: int | None, frame: int | None,
            as_of: str | None) -> None:
    """Print every event that touched a box: who, when, before and after (JSON lines).

    Example:

    \b
        wildlift history --store ./survey --video DJI_0068 --track 3
    """
    import orjson

    from wildlift.annotate import service

    for row in service.history(store_path, video_id=video_id, track_id=track_id, frame=frame,
                               as_of=as_of):
        row["recorded_at"] = row["recorded_at"].isoformat()
        click.echo(orjson.dumps(row).decode())
