"""The simulator suite through the whole pipeline, scored, written up as EVALUATION.md.

Each flight of `wildlift.sim.SUITE` (scenario x seed) is simulated, run through every
stage with the simulator's backends (`wildlift.pipeline.run_video`, the commands'
defaults), measured (`wildlift.eval.report.measure_video`, with the baselines and the
simulated annotator) and pooled by `summarise`. `markdown` lays the figures out beside
the paper's Figure 2; `write_evaluation` replaces only the generated part of the file, so
the discussion written around it stays.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wildlift.errors import InputError
from wildlift.eval.effort import ACCEPT_IOU, ACCEPT_YAW_DEG
from wildlift.eval.report import ALL, NN3D, OURS, measure_video
from wildlift.machine import describe as describe_machine

BEGIN = "<!-- wildlift eval-suite: generated from here -->"
END = "<!-- wildlift eval-suite: generated to here -->"
SIZE = (512, 288)

# The paper's Figure 2 (facts, for comparison): (a) tracking, (b) boxes and effort,
# (c) viewpoints. Species it did not evaluate in a table are absent.
PAPER_TRACKING = {  # species -> method -> (MOTA, IDF1, IDS, Frag, Rec, Pred), GT ids
    "giraffe": ({"ocsort": (0.951, 0.866, 1, 13, 0.952, 28),
                 "bytetrack": (0.981, 0.920, 4, 14, 0.984, 27),
                 "botsort": (0.985, 0.922, 5, 14, 0.989, 26),
                 NN3D: (0.990, 0.918, 10, 14, 1.000, 30),
                 OURS: (0.990, 0.971, 9, 10, 1.000, 23)}, 21),
    "zebra": ({"ocsort": (0.980, 0.942, 1, 12, 0.980, 45),
               "bytetrack": (0.994, 0.955, 6, 11, 0.996, 43),
               "botsort": (0.997, 0.988, 0, 3, 0.997, 41),
               NN3D: (0.998, 0.957, 6, 9, 1.000, 42),
               OURS: (0.998, 0.980, 6, 6, 1.000, 40)}, 39),
    "elephant": ({"ocsort": (0.998, 0.999, 0, 0, 1.000, 10),
                  "bytetrack": (0.993, 0.993, 1, 1, 1.000, 11),
                  "botsort": (0.934, 0.891, 18, 19, 0.959, 30),
                  NN3D: (0.993, 0.997, 0, 0, 1.000, 11),
                  OURS: (0.992, 0.996, 1, 1, 1.000, 10)}, 8),
    "rhino": ({m: (1.0, 1.0, 0, 0, 1.0, 9) for m in ("ocsort", "bytetrack", "botsort", NN3D,
                                                     OURS)}, 9),
    ALL: ({"ocsort": (0.977, 0.936, 2, 25, 0.978, 92),
           "bytetrack": (0.991, 0.956, 11, 26, 0.994, 90),
           "botsort": (0.986, 0.960, 23, 36, 0.990, 106),
           NN3D: (0.996, 0.957, 16, 23, 1.000, 92),
           OURS: (0.996, 0.982, 16, 17, 1.000, 82)}, 77),
}
PAPER_BOXES = {"rhino": (1.00, 0.06), "elephant": (0.80, 0.10), "zebra": (0.96, 0.12),
               ALL: (0.93, 0.10)}  # geometric acceptance, semantic flips
PAPER_KEYFRAMES = {"rhino": 0.024, "elephant": 0.022, "zebra": 0.024, ALL: 0.023}
PAPER_VIEWPOINTS = {  # accuracy, subset accuracy, mean IoU, macro F1
    "rhino": (0.950, 0.750, 0.917, 0.740), "elephant": (0.907, 0.535, 0.845, 0.539),
    "zebra": (0.857, 0.315, 0.763, 0.661)}

LABELS = {OURS: "**WildLIFT-RT**", f"{OURS}:tracker": "WildLIFT-RT, tracker alone (no stitching)",
          f"{OURS}:normalised": "WildLIFT-RT tracker, normalised gates",
          f"{OURS}:absolute": "WildLIFT-RT tracker, absolute gates",
          NN3D: "3D nearest neighbour (no Kalman)",
          "bytetrack:default": "ByteTrack (defaults)", "bytetrack:matched": "ByteTrack (matched)",
          "ocsort:default": "OC-SORT (defaults)", "ocsort:matched": "OC-SORT (matched)",
          "botsort:default": "BoT-SORT (defaults)", "botsort:matched": "BoT-SORT (matched)"}


@dataclass(frozen=True)
class SuiteOptions:
    """What a suite run varies: the reconstruction emulator's ``preset`` and, for
    ablations, the lift's ``min_confidence`` (None: the lift's default)."""

    preset: str = "realistic"
    min_confidence: float | None = None


def suite_entries(scenarios: Sequence[str], seeds: Sequence[int], frames: int | None = None
                  ) -> list[tuple[str, int, int]]:
    """(scenario, seed, frames) for every scenario of the suite (or of ``scenarios``) and
    every seed given, any seed: seeds other than the suite's are how method changes are
    judged. Frames default to the scenario's in the suite."""
    from wildlift.sim import SUITE

    suite_frames = {e.scenario: e.frames for e in SUITE}
    unknown = sorted(set(scenarios) - set(suite_frames))
    if unknown:
        raise InputError(f"unknown scenario {', '.join(unknown)}; the suite has "
                         f"{', '.join(sorted(suite_frames))}")
    if not seeds:
        raise InputError("no seeds given")
    chosen = [s for s in suite_frames if not scenarios or s in scenarios]
    return [(s, seed, frames or suite_frames[s]) for s in chosen for seed in seeds]


def run_flight(scenario: str, seed: int, frames: int, work: str,
               size: tuple[int, int] = SIZE,
               options: SuiteOptions = SuiteOptions()) -> dict[str, Any]:
    """One suite flight, simulated, run and measured in ``work`` (removed after)."""
    from wildlift.pipeline import PipelineSettings, run_video
    from wildlift.rt.lift import LiftConfig
    from wildlift.sim import SimOptions, reconstruction_preset, simulate

    began = time.perf_counter()
    flight = Path(work) / f"{scenario}-{seed}"
    store = Path(work) / f"store-{scenario}-{seed}"
    settings = PipelineSettings()
    if options.min_confidence is not None:
        settings = dataclasses.replace(settings, lift=LiftConfig(
            min_confidence=options.min_confidence))
    try:
        simulate(flight, scenario, seed, frames=frames, size=size,
                 options=SimOptions(reconstruction=reconstruction_preset(options.preset)))
        species = sorted({a["species"] for a in
                          json.loads((flight / "scene.json").read_text())["animals"]})
        run_video(store, flight / "video.mp4", prompt=species, telemetry=flight / "video.SRT",
                  video_id="v", settings=settings)
        raw = measure_video(store, "v", flight, name=f"{scenario}-{seed}", annotator=True)
    finally:
        shutil.rmtree(flight, ignore_errors=True)
        shutil.rmtree(store, ignore_errors=True)
    raw["scenario"], raw["seed"] = scenario, seed
    raw["reconstruction"] = options.preset
    raw["min_confidence"] = settings.lift.min_confidence
    raw["seconds"] = time.perf_counter() - began
    return raw


def run_suite(entries: Sequence[tuple[str, int, int]], *, workers: int = 2,
              size: tuple[int, int] = SIZE, raw_dir: Path | None = None,
              options: SuiteOptions = SuiteOptions(),
              say: Callable[[str], None] = lambda _: None) -> list[dict[str, Any]]:
    """Run (scenario, seed, frames) entries in ``workers`` processes; each result is also
    written to ``raw_dir`` (when given) as it arrives, so a long run can be re-summarised."""
    if not entries:
        raise InputError("no suite entries to run")
    results = []
    with tempfile.TemporaryDirectory(prefix="wildlift-eval-suite-") as work:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max(1, workers), mp_context=context) as pool:
            futures = [pool.submit(run_flight, s, seed, n, work, size, options)
                       for s, seed, n in entries]
            for future in futures:
                raw = future.result()
                results.append(raw)
                if raw_dir is not None:
                    Path(raw_dir).mkdir(parents=True, exist_ok=True)
                    (Path(raw_dir) / f"{raw['name']}.json").write_text(json.dumps(raw))
                say(f"{raw['name']}: {raw['seconds']:.0f} s")
    return results


def load_raw(raw_dir: Path) -> list[dict[str, Any]]:
    """Results written by `run_suite` to ``raw_dir``."""
    files = sorted(Path(raw_dir).glob("*.json"))
    if not files:
        raise InputError(f"{raw_dir}: no suite results (*.json) to summarise")
    return [json.loads(f.read_text()) for f in files]


# --- the write-up ---------------------------------------------------------------------------


def _f(value: float | None, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f} %"


def _groups(table: Mapping[str, Any]) -> list[str]:
    return sorted(g for g in table if g not in (ALL, "occlusion")) + (
        [ALL] if ALL in table else [])


def tracking_tables(summary: Mapping[str, Any], protocol: str) -> str:
    tracking = summary["tracking"][protocol]
    fp_head = " | of them false positives only" if protocol == "detections" else ""
    lines = []
    for group in _groups(tracking):
        paper, paper_gt = PAPER_TRACKING.get(group, ({}, None))
        gt = next(iter(tracking[group].values()))["GT_IDs"]
        lines += [f"**{group}** ({gt:.0f} true identities; paper: "
                  f"{paper_gt if paper_gt is not None else 'not evaluated'})", "",
                  "| method | MOTA | IDF1 | HOTA | IDS | Frag | recall | predicted ids"
                  f"{fp_head} | paper MOTA | paper IDF1 | paper IDS | paper Frag | "
                  "paper recall | paper predicted |",
                  "|---|---|---|---|---|---|---|---|" + "---|" * (6 + bool(fp_head))]
        for method, r in tracking[group].items():
            base, _, setting = method.partition(":")
            p = paper.get(base) if setting in ("", "default") else None
            fp = f" {r['false_positive_ids']} |" if fp_head else ""
            ours = (f"| {LABELS.get(method, method)} | {r['MOTA']:.3f} | {r['IDF1']:.3f} | "
                    f"{r['HOTA']:.3f} | {r['IDSW']:.0f} | {r['Frag']:.0f} | {r['Recall']:.3f} | "
                    f"{r['IDs']:.0f} |{fp}")
            paper_cells = (" | ".join([f"{p[0]:.3f}", f"{p[1]:.3f}", str(p[2]), str(p[3]),
                                       f"{p[4]:.3f}", str(p[5])]) if p
                           else " | ".join(["-"] * 6))
            lines.append(f"{ours} {paper_cells} |")
        lines.append("")
    return "\n".join(lines)


def boxes_table(summary: Mapping[str, Any]) -> str:
    boxes = summary["boxes"]
    lines = ["| species | boxes | acceptable against the truth | IoU >= 0.5 | yaw within "
             f"{ACCEPT_YAW_DEG:.0f} deg | median IoU | acceptable against the "
             "reconstruction | median IoU there | heading flips (motion heading) | "
             "flips of PCA's signs | paper acceptance | paper flips |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for group in _groups(boxes):
        b = boxes[group]
        p = PAPER_BOXES.get(group)
        recon = (f"{b['accepted_recon']} ({_pct(b['acceptance_recon'])})"
                 if b.get("acceptance_recon") is not None else "n/a")
        lines.append(f"| {group} | {b['boxes']} | {b['accepted']} ({_pct(b['acceptance'])}) | "
                     f"{_pct(b['iou_ge_0.5'])} | {_pct(b['yaw_ok'])} | {b['median_iou']:.3f} | "
                     f"{recon} | {_f(b.get('median_iou_recon'))} | "
                     f"{b['flips']} ({_pct(b['flip_rate'])}) | {_pct(b['flip_rate_pca'])} | "
                     f"{_pct(p[0]) if p else '-'} | {_pct(p[1]) if p else '-'} |")
    return "\n".join(lines)


def preset_of(raws: Sequence[Mapping[str, Any]]) -> str:
    """The reconstruction preset a run's flights were simulated with (runs from before
    the presets: harsh); "mixed" when they differ."""
    presets = {r.get("reconstruction", "harsh") for r in raws}
    return presets.pop() if len(presets) == 1 else "mixed"


def headline_table(runs: Sequence[tuple[Mapping[str, Any], Sequence[Mapping[str, Any]]]]
                   ) -> str:
    """The headline figures of several runs (summary, raws) side by side, one row each."""
    lines = ["| reconstruction | flights | IDF1 | predicted / true identities | acceptable "
             "against the truth | against the reconstruction | heading flips | keyframe "
             "ratio (confidence rule) | viewpoint accuracy |",
             "|---|---|---|---|---|---|---|---|---|"]
    for summary, raws in runs:
        ours = summary["tracking"]["detections"].get(ALL, {}).get(OURS)
        boxes = summary["boxes"].get(ALL, {})
        effort = (summary.get("effort_confidence", {}).get(ALL)
                  or summary["effort"].get(ALL, {}))
        views = summary["viewpoints"].get(ALL, {})
        ids = f"{ours['IDs']:.0f} / {ours['GT_IDs']:.0f}" if ours else "n/a"
        lines.append(
            f"| {preset_of(raws)} | {len(raws)} | {_f(ours['IDF1']) if ours else 'n/a'} | "
            f"{ids} | {_pct(boxes.get('acceptance'))} | {_pct(boxes.get('acceptance_recon'))} "
            f"| {_pct(boxes.get('flip_rate'))} | {_pct(effort.get('keyframe_ratio'))} | "
            f"{_f(views.get('accuracy'))} |")
    return "\n".join(lines)


def effort_table(summary: Mapping[str, Any]) -> str:
    lines = ["| species | rule | tracks | frames | acceptable as fitted | frames looked at | "
             "keyframes (ratio) | edit events | every frame acceptable | paper keyframe "
             "ratio |", "|---|---|---|---|---|---|---|---|---|---|"]
    for key, rule in (("effort_confidence", "confidence"), ("effort", "oracle")):
        effort = summary.get(key, {})
        for group in _groups(effort):
            e = effort[group]
            p = PAPER_KEYFRAMES.get(group)
            lines.append(f"| {group} | {rule} | {e['tracks']} | {e['frames']} | "
                         f"{_pct(e['accepted_before'])} | {e.get('looked', '-')} | "
                         f"{e['keyframes']} ({_pct(e['keyframe_ratio'])}) | {e['edits']} | "
                         f"{'yes' if e['finished'] else 'no'} | {_pct(p) if p else '-'} |")
    return "\n".join(lines)


def viewpoint_tables(summary: Mapping[str, Any]) -> str:
    views = summary["viewpoints"]
    faces = ("front", "back", "left", "right", "top")
    lines = ["| species | decisions | accuracy | subset accuracy | mean IoU | macro F1 | "
             "precision | recall | ROC AUC | paper accuracy | paper subset | paper IoU | "
             "paper macro F1 |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for group in _groups(views):
        v = views[group]
        p = PAPER_VIEWPOINTS.get(group)
        paper = " | ".join(f"{x:.3f}" for x in p) if p else " | ".join(["-"] * 4)
        lines.append(f"| {group} | {v['n']} | {_f(v['accuracy'])} | {_f(v['subset_accuracy'])} "
                     f"| {_f(v['mean_iou'])} | {_f(v['macro_f1'])} | {_f(v['precision'])} | "
                     f"{_f(v['recall'])} | {_f(v['auc_all'])} | {paper} |")
    lines += ["", "Per face, F1 / ROC AUC (n/a: the face is never truly visible, or always):",
              "", "| species | " + " | ".join(faces) + " |",
              "|---|" + "---|" * len(faces)]
    for group in _groups(views):
        v = views[group]
        lines.append(f"| {group} | " + " | ".join(
            f"{_f(v['f1'][face], 2)} / {_f(v['auc'][face], 2)}" for face in faces) + " |")
    occ = views.get("occlusion")
    if occ:
        lines += ["", f"Occlusion by other animals (percent of a face's samples), mean "
                  f"absolute error against the renderer's ray test on the real bodies: "
                  f"**{_f(occ['pipeline_mae'], 1)} points** over {occ['pipeline_pairs']} "
                  f"faces with the pipeline's boxes, {_f(occ['true_box_mae'], 1)} points over "
                  f"{occ['true_box_pairs']} with the true boxes (the error of a box standing "
                  "in for a body)."]
    return "\n".join(lines)


def goals(summary: Mapping[str, Any]) -> list[tuple[str, str, bool]]:
    """The issue's goals: (goal, what we measured, met)."""
    out = []
    tracking = summary["tracking"]["detections"].get(ALL, {})
    if OURS in tracking:
        ours = tracking[OURS]
        others = {m: r["IDF1"] for m, r in tracking.items() if not m.startswith(OURS)}
        best = max(others.items(), key=lambda kv: kv[1]) if others else None
        met = ours["IDF1"] >= 0.98 and (best is None or ours["IDF1"] > best[1])
        out.append(("overall IDF1 >= 0.98 and above every baseline",
                    f"{ours['IDF1']:.3f}" + (f"; best baseline {LABELS.get(best[0], best[0])} "
                                             f"{best[1]:.3f}" if best else ""), met))
        out.append(("recall 1.0 wherever detections exist", f"{ours['Recall']:.4f}",
                    ours["Recall"] >= 1.0))
        off = abs(ours["IDs"] - ours["GT_IDs"]) / max(ours["GT_IDs"], 1)
        out.append(("predicted identities within 5 % of the truth",
                    f"{ours['IDs']:.0f} for {ours['GT_IDs']:.0f} ({100 * off:.0f} % off)",
                    off <= 0.05))
    boxes = summary["boxes"].get(ALL)
    if boxes:
        out.append(("geometric acceptance >= 93 % against the truth", _pct(boxes["acceptance"]),
                    boxes["acceptance"] >= 0.93))
        if boxes.get("acceptance_recon") is not None:
            out.append(("geometric acceptance >= 93 % against the reconstruction (the "
                        "paper's sense)", _pct(boxes["acceptance_recon"]),
                        boxes["acceptance_recon"] >= 0.93))
        out.append(("heading flips <= 3 % after the motion heading", _pct(boxes["flip_rate"]),
                    boxes["flip_rate"] <= 0.03))
    views = {g: v for g, v in summary["viewpoints"].items() if g not in (ALL, "occlusion")}
    if views:
        worst = min(views.items(), key=lambda kv: kv[1]["accuracy"])
        out.append(("viewpoint accuracy >= 0.95 for every species",
                    ", ".join(f"{g} {v['accuracy']:.3f}" for g, v in sorted(views.items())),
                    worst[1]["accuracy"] >= 0.95))
    return out


def markdown(summary: Mapping[str, Any], *, about: str = "",
             compare: Sequence[tuple[Mapping[str, Any], Sequence[Mapping[str, Any]]]] = (),
             raws: Sequence[Mapping[str, Any]] = ()) -> str:
    """The generated part of EVALUATION.md; ``compare`` holds other runs (summary, raws)
    whose headline figures go beside this run's (``raws``)."""
    rows = [f"| {g} | {m} | {'met' if ok else '**not met**'} |" for g, m, ok in goals(summary)]
    methods = ", ".join(LABELS.get(m, m).strip("*") for m in next(
        iter(summary["tracking"]["detections"].values()), {}))
    return "\n".join([
        BEGIN, "", about, "",
        "### Goals", "", "| goal | measured | |", "|---|---|---|", *rows, "",
        "### (a) Tracking, the paper's protocol (truth = the detections, with identities)", "",
        "Every method is given the same detections (each mask's box, score and class) and "
        "scored by TrackEval on the same boxes; only identities differ. Methods: "
        f"{methods}. Paper numbers sit on the defaults rows (the paper does not state its "
        "baselines' settings).", "",
        tracking_tables(summary, "detections"),
        "### (a') Tracking against every visible animal (segmentation misses and merges "
        "count)", "", tracking_tables(summary, "visible"),
        f"### (b) Boxes: geometric acceptance (3D IoU >= {ACCEPT_IOU} and yaw within "
        f"{ACCEPT_YAW_DEG:.0f} degrees) and heading flips", "",
        "Against the truth: the true box carried into the reconstruction by its similarity "
        "(the measure of training-data quality). Against the reconstruction: the box a "
        "person would draw on the point cloud, the true body put through the emulator's "
        "frame-wide distortion (the paper's 93 % was such a judgement; "
        "docs/emulation.md).", "", boxes_table(summary), "",
        "### (b') Annotation effort: the simulated annotator", "",
        "It sets the true box and a full keyframe through the edit service at a frame whose "
        "box is not acceptable, until every frame of the track is acceptable. Rule "
        "*confidence*: it looks at the frames in the order of the fit's `boxes.confidence`, "
        "lowest first, as a person using the box tool's \"next frame to check\" would; "
        "rule *oracle*: it knows the truth everywhere and fixes the worst frame first.", "",
        effort_table(summary), "",
        "### (c) Viewpoints: visibility per face against the true boxes (threshold 0.1 on "
        "n . v for both)", "", viewpoint_tables(summary), "",
        "Notes: " + ("; ".join(summary["notes"]) if summary["notes"] else "none") + ".", "",
        *(["### Under each reconstruction preset", "",
           "The same flights under each of the reconstruction emulator's presets "
           "(`--reconstruction`), this run first:", "",
           headline_table([(summary, raws), *compare]), ""] if compare else []),
        END])


def write_evaluation(path: Path, generated: str) -> None:
    """Put ``generated`` between the markers of ``path`` (appended if it has none, the
    file made if missing); everything around the markers is kept."""
    path = Path(path)
    text = path.read_text() if path.exists() else "# Evaluation\n"
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        tail = rest.split(END, 1)[1]
        text = head + generated + tail
    else:
        text = text.rstrip("\n") + "\n\n" + generated + "\n"
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def describe_run(raws: Sequence[Mapping[str, Any]], *, seconds: float | None,
                 size: tuple[int, int] = SIZE) -> str:
    flights = ", ".join(sorted(r["name"] for r in raws))
    frames = sum(r["frames"] for r in raws)
    took = f" in {seconds / 60:.0f} minutes" if seconds else ""
    return (f"Generated by `wildlift eval-suite` from {len(raws)} simulated flights ({flights}; "
            f"{frames:,} frames at {size[0]}x{size[1]}){took} on {describe_machine()}. Every "
            "stage ran with the commands' defaults and the simulator's reconstruction and "
            f"segmentation backends (seed 0), the reconstruction under the `{preset_of(raws)}` "
            f"preset{_confidence_note(raws)}.")


def _confidence_note(raws: Sequence[Mapping[str, Any]]) -> str:
    values = {r.get("min_confidence", 1.0) for r in raws}
    return "" if values == {1.0} else (
        f", the lift's confidence threshold {', '.join(f'{v:g}' for v in sorted(values))}")

