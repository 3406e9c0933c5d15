"""WildLIFT-RT commands: ``ingest``, ``reconstruct``, ``segment``, ``track``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import click

from wildlift.cli.options import store_option


def cut3r_options(command: Callable) -> Callable:
    """--cut3r-src, --checkpoint and --trust-checkpoint, shared by reconstruct and run."""
    for option in reversed((
            click.option("--cut3r-src", type=click.Path(file_okay=False, path_type=Path),
                         help="cut3r: the user's CUT3R checkout."),
            click.option("--checkpoint", type=click.Path(dir_okay=False, path_type=Path),
                         help="cut3r: the model checkpoint (.pth or .safetensors)."),
            click.option("--trust-checkpoint", is_flag=True,
                         help="cut3r: load a checkpoint that pickles more than weights (runs "
                              "its pickled code: only for a file from a source you trust)."))):
        command = option(command)
    return command


def _say(result, what: str) -> None:
    counts = ", ".join(f"{n} {k}" for k, n in result.counts.items())
    where = (f"; the store is held by process {result.held_by}, so the events wait in "
             f"{result.segment}" if result.segment else "")
    click.echo(f"{result.video_id}: {what} run {result.run_id}: {counts}{where}")
    for warning in result.warnings:
        click.echo(f"warning: {warning}", err=True)


def _prompt(value: str | None) -> list[str]:
    return [p.strip() for p in (value or "").replace(".", ",").split(",") if p.strip()]


@click.command()
@store_option
@click.argument("video", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--telemetry", type=click.Path(dir_okay=False, path_type=Path),
              help="DJI SRT or AirData CSV flight log, matched to frames by time.")
@click.option("--prompt", help="Species to look for, comma-separated (e.g. 'zebra, giraffe').")
@click.option("--fps", type=float, help="Frames per second to sample (default: every frame).")
@click.option("--video-id", help="Name of the video in the store (default: the file name, or "
                                 "the name and the start of its hash when another file has it).")
@click.option("--replace", is_flag=True,
              help="Start the video over: make VIDEO the video of its id although the store "
                   "has another file under it (recorded), or ingest the same file again "
                   "after later stages ran (their rows leave the views; every run stays in "
                   "the history).")
@click.option("--partial-telemetry", is_flag=True,
              help="Use telemetry that has cues for under 90 % of the frames (refused "
                   "otherwise; frames without a cue are named either way).")
def ingest(store_path: Path, video: Path, telemetry: Path | None, prompt: str | None,
           fps: float | None, video_id: str | None, replace: bool,
           partial_telemetry: bool) -> None:
    """Register VIDEO: its hash, frame rate, size and frames; sample frames and match
    the telemetry to them by timestamp (never by frame counter).

    Example:

    \b
        wildlift ingest --store ./survey DJI_0068.MP4 --telemetry DJI_0068.SRT \\
            --prompt zebra --fps 10
    """
    from wildlift.rt import service

    _say(service.ingest(store_path, video, telemetry=telemetry, prompt=_prompt(prompt), fps=fps,
                        video_id=video_id, replace=replace,
                        partial_telemetry=partial_telemetry), "ingest")


@click.command()
@store_option
@click.argument("video_id")
@click.option("--backend", type=click.Choice(["precomputed", "synthetic", "cut3r"]),
              required=True, help="Where the reconstruction comes from.")
@click.option("--input", "input_dir", type=click.Path(file_okay=False, path_type=Path),
              help="precomputed: a CUT3R demo output folder; synthetic: a `wildlift sim` folder.")
@click.option("--index", type=click.Choice(["frame", "source_frame"]), default="frame",
              show_default=True,
              help="precomputed: whether view numbers count sampled frames or video frames.")
@cut3r_options
@click.option("--seed", type=int, default=0, show_default=True, help="synthetic: emulator seed.")
def reconstruct(store_path: Path, video_id: str, backend: str, input_dir: Path | None, index: str,
                cut3r_src: Path | None, checkpoint: Path | None, trust_checkpoint: bool,
                seed: int) -> None:
    """Reconstruct VIDEO_ID: per frame a camera pose, intrinsics and a depth map (stored
    as artifacts, from which the pointmap follows).

    Example:

    \b
        wildlift reconstruct --store ./survey DJI_0068 --backend precomputed --input ./cut3r_out
    """
    from wildlift.rt import backends, service

    chosen = backends.reconstruction_backend(backend, input_dir=input_dir, index=index,
                                             cut3r_src=cut3r_src, checkpoint=checkpoint,
                                             seed=seed, trust_checkpoint=trust_checkpoint)
    _say(service.reconstruct(store_path, video_id, chosen), "reconstruct")


@click.command()
@store_option
@click.argument("video_id")
@click.option("--backend", type=click.Choice(["precomputed", "synthetic", "grounded-sam2"]),
              required=True, help="Where the instance masks come from.")
@click.option("--input", "input_dir", type=click.Path(file_okay=False, path_type=Path),
              help="precomputed: a folder of Grounded-SAM-2 *_results.json; synthetic: a "
                   "`wildlift sim` folder.")
@click.option("--prompt", help="Species to look for (default: the ingest's prompt).")
@click.option("--index", type=click.Choice(["frame", "source_frame"]), default="frame",
              show_default=True,
              help="precomputed: whether file numbers count sampled frames or video frames.")
@click.option("--models", type=click.Path(file_okay=False, path_type=Path),
              help="grounded-sam2: folder with grounding-dino/ and sam2/ model folders.")
@click.option("--tile", type=int, help="grounded-sam2: tile size in pixels for small animals.")
@click.option("--seed", type=int, default=0, show_default=True, help="synthetic: emulator seed.")
def segment(store_path: Path, video_id: str, backend: str, input_dir: Path | None,
            prompt: str | None, index: str, models: Path | None, tile: int | None,
            seed: int) -> None:
    """Segment VIDEO_ID: instance masks (COCO RLE) with class, box and score per frame.

    Example:

    \b
        wildlift segment --store ./survey DJI_0068 --backend precomputed --input ./gsam2_out
    """
    from wildlift.rt import backends, service

    chosen = backends.segmentation_backend(backend, input_dir=input_dir, index=index,
                                           models=models, tile=tile, seed=seed)
    _say(service.segment(store_path, video_id, chosen, _prompt(prompt) or None), "segment")


@click.command()
@store_option
@click.argument("video_id")
@click.option("--scale-mode", type=click.Choice(["absolute", "normalised"]),
              default="normalised", show_default=True,
              help="normalised: gates in units of the median animal size, for "
                   "reconstructions of unknown scale; absolute: the paper's gates in "
                   "reconstruction units.")
@click.option("--delta-max", type=float, help="Association distance (default: the paper's 8.0).")
@click.option("--birth-evidence", type=click.FloatRange(min=0.0), default=1.0,
              show_default=True,
              help="Evidence a new track needs to become an identity: the sum of its "
                   "detections' scores, each after the first times its 3D consistency "
                   "(0: every track is one, the paper). A track that never gathers it "
                   "gives its detections no track, with the reason in `detections`.")
@click.option("--along-ray-weight", type=click.FloatRange(min=0.0, min_open=True, max=1.0),
              default=0.25, show_default=True,
              help="Weight of a distance's part along the camera's viewing ray in the gates "
                   "and the cost (1: every direction alike, the paper): a reconstruction's "
                   "depth errs along the rays, its directions do not.")
@click.option("--paper", is_flag=True,
              help="The paper's tracker: --scale-mode absolute --birth-evidence 0 "
                   "--along-ray-weight 1 and its dormant pool (20 frames active, 100 "
                   "dormant; each option given as well wins).")
@click.option("--min-confidence", type=click.FloatRange(min=1.0), default=1.0,
              show_default=True,
              help="Lift only pixels whose reconstruction confidence is at least this "
                   "(CUT3R's is >= 1; its demo shows points from 1.5). Recorded with the run.")
def track(store_path: Path, video_id: str, scale_mode: str, delta_max: float | None,
          birth_evidence: float, along_ray_weight: float, paper: bool,
          min_confidence: float) -> None:
    """Lift every mask of VIDEO_ID to a 3D cluster and track the clusters (Kalman filter,
    Hungarian assignment, dormant pool for re-identification).

    Example:

    \b
        wildlift track --store ./survey DJI_0068
        wildlift track --store ./survey DJI_0068 --min-confidence 1.5
        wildlift track --store ./survey DJI_0068 --paper --along-ray-weight 0.25
        wildlift query --store ./survey "SELECT * FROM tracklets"
    """
    import dataclasses

    from wildlift.rt import service
    from wildlift.rt.lift import LiftConfig
    from wildlift.rt.track import TrackerConfig

    given = {name: value for name, value in (("scale_mode", scale_mode),
                                             ("birth_evidence", birth_evidence),
                                             ("along_ray_weight", along_ray_weight))
             if click.get_current_context().get_parameter_source(name)
             is not click.core.ParameterSource.DEFAULT}
    config = TrackerConfig.paper(**given) if paper else TrackerConfig(**given)
    if delta_max is not None:
        config = dataclasses.replace(config, delta_max=delta_max)
    _say(service.track_video(store_path, video_id, tracker_config=config,
                             lift_config=LiftConfig(min_confidence=min_confidence)), "track")
