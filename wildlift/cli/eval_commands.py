"""Evaluation commands: ``eval`` (one video against its simulated truth) and
``eval-suite`` (the simulator suite, written up as EVALUATION.md)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import click

from wildlift.cli.options import store_option


@click.command("eval")
@store_option
@click.argument("video_id")
@click.option("--ground-truth", "flight", required=True,
              type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="The simulated flight's folder (the one `wildlift sim` wrote).")
@click.option("--format", "fmt", type=click.Choice(["table", "json"]), default="table",
              show_default=True)
@click.option("--baselines/--no-baselines", default=True, show_default=True,
              help="Also track the same detections with ByteTrack, OC-SORT, BoT-SORT and "
                   "the no-Kalman 3D ablation.")
@click.option("--annotator", is_flag=True,
              help="Also simulate an annotator correcting keyframes (on a scratch copy; "
                   "the store is only read).")
def eval_command(store_path: Path, video_id: str, flight: Path, fmt: str, baselines: bool,
                 annotator: bool) -> None:
    """Score a video's tracks, boxes and viewpoints against the simulated flight it came
    from: TrackEval's CLEAR, Identity, HOTA and Count, geometric acceptance and heading
    flips, per-face visibility accuracy, F1 and ROC AUC, occlusion error.

    Example:

    \b
        wildlift sim ./flight --scenario zebra-herd --size 512x288
        wildlift run --store ./survey ./flight/video.mp4 --prompt zebra --video-id v
        wildlift eval --store ./survey v --ground-truth ./flight --annotator
    """
    from wildlift.eval.report import measure_video, summarise
    from wildlift.eval.suite import markdown

    summary = summarise([measure_video(store_path, video_id, flight, baselines=baselines,
                                       annotator=annotator)])
    if fmt == "json":
        click.echo(json.dumps(summary, indent=2))
        return
    text = markdown(summary, about=f"`{video_id}` of {store_path} against {flight}.")
    click.echo("\n".join(line for line in text.splitlines() if not line.startswith("<!--")))


@click.command("eval-suite")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path),
              default=Path("EVALUATION.md"), show_default=True,
              help="The write-up; only its generated part is replaced.")
@click.option("--scenario", "scenarios", multiple=True,
              help="Only these scenarios (repeatable)  [default: the whole suite].")
@click.option("--seeds", default="0,1", show_default=True,
              help="Comma-separated seeds, any (the suite's are 0 and 1; judge method "
                   "changes on others).")
@click.option("--reconstruction", "preset", type=click.Choice(["realistic", "harsh", "clean"]),
              default="realistic", show_default=True,
              help="The reconstruction emulator's preset (see `wildlift sim --help`).")
@click.option("--min-confidence", type=float,
              help="The lift's confidence threshold, for ablations  [default: the lift's].")
@click.option("--compare", "compare", multiple=True,
              type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Another run's --raw folder (e.g. under another preset) whose headline "
                   "figures go in a table beside this run's (repeatable).")
@click.option("--frames", type=int, help="Frames per flight  [default: the suite's, 200].")
@click.option("--workers", type=int, default=2, show_default=True,
              help="Flights run at once, one process each.")
@click.option("--raw", "raw_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Also keep each flight's measurements here as JSON.")
@click.option("--from-raw", "from_raw", type=click.Path(exists=True, file_okay=False,
                                                        path_type=Path),
              help="Summarise measurements kept by an earlier --raw instead of running.")
def eval_suite(out: Path, scenarios: tuple[str, ...], seeds: str, preset: str,
               min_confidence: float | None, compare: tuple[Path, ...], frames: int | None,
               workers: int, raw_dir: Path | None, from_raw: Path | None) -> None:
    """Run the simulator suite (scenarios x seeds) through every stage, score it with
    the baselines and the simulated annotator, and write the paper's Figure 2 tables,
    ours beside the paper's, into EVALUATION.md.

    Example:

    \b
        wildlift eval-suite --out EVALUATION.md --raw ./eval-raw/realistic
        wildlift eval-suite --reconstruction harsh --raw ./eval-raw/harsh --out /tmp/h.md
        wildlift eval-suite --from-raw ./eval-raw/realistic --compare ./eval-raw/harsh
        wildlift eval-suite --scenario zebra-crossing --seeds 31 --frames 60 --out /tmp/e.md
    """
    from wildlift.errors import InputError
    from wildlift.eval import suite
    from wildlift.eval.report import summarise

    began = time.perf_counter()
    others = [suite.load_raw(folder) for folder in compare]
    if from_raw is not None:
        raws = suite.load_raw(from_raw)
        seconds = None
    else:
        try:
            wanted = sorted({int(s) for s in seeds.split(",") if s.strip()})
        except ValueError:
            raise InputError(f"--seeds takes comma-separated integers, got {seeds!r}") from None
        entries = suite.suite_entries(scenarios, wanted, frames)
        raws = suite.run_suite(entries, workers=workers, raw_dir=raw_dir,
                               options=suite.SuiteOptions(preset, min_confidence),
                               say=lambda line: click.echo(line, err=True))
        seconds = time.perf_counter() - began
    summary = summarise(raws)
    suite.write_evaluation(out, suite.markdown(summary, about=suite.describe_run(
        raws, seconds=seconds), raws=raws, compare=[(summarise(r), r) for r in others]))
    met = sum(ok for _, _, ok in suite.goals(summary))
    click.echo(f"{out}: {len(raws)} flights; {met} of {len(suite.goals(summary))} goals met")
