"""The box fit's ablation on held-out simulator flights: every fit option on, each off in
turn, scored against the truth and against the reconstruction; ``write`` puts the tables
in EVALUATION.md between its markers.

    .venv/bin/python benchmarks/fit_ablation.py prepare WORK --seeds 61,62 --preset realistic
    .venv/bin/python benchmarks/fit_ablation.py score WORK
    .venv/bin/python benchmarks/fit_ablation.py write WORK [--out EVALUATION.md]

``prepare`` simulates every scenario of the suite at the given seeds (never the suite's 0
and 1: these are held-out flights), runs each through tracking with the commands'
defaults and keeps the stores in WORK. ``score`` fits every prepared store with each
configuration in memory (the fit's own core, `wildlift.annotate.track_fit`), never
writing to the stores, scores the boxes with the evaluation's own truth
(`wildlift.eval.boxes`) and keeps the figures in WORK/ablation.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SIZE = (512, 288)


def _prepare_one(work: str, scenario: str, seed: int, frames: int, preset: str) -> str:
    from wildlift.pipeline import run_video
    from wildlift.sim import SimOptions, reconstruction_preset, simulate

    name = f"{preset}-{scenario}-{seed}"
    flight, store = Path(work) / "flights" / name, Path(work) / "stores" / name
    if (store / "done").is_file():
        return f"{name}: kept"
    shutil.rmtree(store, ignore_errors=True)
    shutil.rmtree(flight, ignore_errors=True)
    began = time.perf_counter()
    simulate(flight, scenario, seed, frames=frames, size=SIZE,
             options=SimOptions(reconstruction=reconstruction_preset(preset)))
    species = sorted({a["species"] for a in
                      json.loads((flight / "scene.json").read_text())["animals"]})
    run_video(store, flight / "video.mp4", prompt=species, telemetry=flight / "video.SRT",
              video_id="v")
    (store / "done").write_text(json.dumps({"scenario": scenario, "seed": seed,
                                            "preset": preset, "flight": str(flight)}))
    return f"{name}: {time.perf_counter() - began:.0f} s"


def prepare(work: Path, seeds: list[int], preset: str, frames: int, workers: int) -> None:
    from wildlift.sim import SUITE

    scenarios = sorted({e.scenario for e in SUITE})
    if {0, 1} & set(seeds):
        raise SystemExit("seeds 0 and 1 are the suite's: pick held-out seeds")
    jobs = [(str(work), scenario, s, frames, preset) for scenario in scenarios
            for s in sorted(seeds)]
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=context) as pool:
        for line in pool.map(_prepare_one, *zip(*jobs, strict=True)):
            print(line, flush=True)


ALL_ON = "all on (the defaults)"


def configurations() -> dict[str, Any]:
    """The ablation's rows: the defaults, each option off in turn, all off, and the fit
    before the track-level fit (per-frame PCA, `fit_video` until this fit)."""
    from wildlift.annotate.track_fit import FitSettings

    base = FitSettings()
    rows: dict[str, Any] = {ALL_ON: base}
    toggles = {"yaw chosen over the track": {"smooth_yaw": False},
               "track dimensions": {"track_dims": False},
               "species proportions": {"shape_prior": False},
               "amodal centre": {"amodal": False},
               "steadied motion for the heading": {"steady_motion": False},
               "the head cue": {"head_weight": 0.0}}
    for name, change in toggles.items():
        rows[f"without {name}"] = dataclasses.replace(base, **change)
    rows["head cue at full weight end-on too"] = dataclasses.replace(base, head_across=0.0)
    rows["with the size prior in metres"] = dataclasses.replace(base, size_prior=True)
    rows["near surface at the median distance"] = dataclasses.replace(base, range_quantile=0.5)
    rows["yaw from the outline"] = dataclasses.replace(base, yaw_from="silhouette")
    rows["with the ground's range at half weight"] = dataclasses.replace(base,
                                                                         ground_range=0.5)
    rows["all off"] = dataclasses.replace(base, smooth_yaw=False, track_dims=False,
                                          shape_prior=False, amodal=False,
                                          steady_motion=False, head_weight=0.0)
    rows["per-frame PCA (before)"] = None
    return rows


class _Flight:
    """One prepared store's clusters (per mask erosion) and its truth, kept in memory."""

    def __init__(self, store: Path) -> None:
        from wildlift import reads
        from wildlift.eval.boxes import match_detections_to_truth, store_reconstruction_truth
        from wildlift.session import Session

        info = json.loads((store / "done").read_text())
        self.name = store.name
        self.flight = Path(info["flight"])
        self.session = Session.open(store)
        self.truth, why = store_reconstruction_truth(self.session, "v", self.flight)
        if self.truth is None:
            raise SystemExit(f"{store}: {why}")
        scene = json.loads((self.flight / "scene.json").read_text())
        self.species = {int(a["track_id"]): a["species"] for a in scene["animals"]}
        record = reads.video(self.session, "v", need_file=False)
        dets = reads.tracked_detections(self.session, "v")
        matches = match_detections_to_truth(self.flight, [
            {"frame": d["frame"], "rle": d["rle"], "size": [record.height, record.width]}
            for d in dets])
        self.true_id = {(d["frame"], d["det_id"]): m.track_id
                        for d, m in zip(dets, matches, strict=True)}
        self.classes = reads.track_classes(self.session, "v")
        self._clusters: list[Any] | None = None
        self.scale: Any = None
        self._recon_boxes: dict[tuple[int, int], Any] = {}

    def clusters(self) -> list[Any]:
        """The lifted clusters of every track (as the fit lifts them), in frame order;
        the video's metric scale is measured on the way (`scale`)."""
        import dataclasses as dc

        from wildlift.annotate.service import DEPTH_MEDIAN, fit_input, lift_tracks
        from wildlift.rt.lift import LiftConfig

        if self._clusters is None:
            given = fit_input(self.session, "v")
            config = dc.replace(LiftConfig(**given.track_run.settings["lift"]),
                                depth_median=DEPTH_MEDIAN)
            by_track, self.scale = lift_tracks(given, config, boxes=True, ground=True)
            self._clusters = [c for rows in by_track.values() for c in rows]
        return self._clusters

    def recon_boxes(self, keys: list[tuple[int, int]]) -> Any:
        from wildlift.eval.boxes import reconstruction_boxes

        missing = [k for k in keys if k not in self._recon_boxes]
        if missing:
            boxes = reconstruction_boxes(self.flight, [f for f, _ in missing],
                                         [t for _, t in missing], truth=self.truth)
            for i, k in enumerate(missing):
                self._recon_boxes[k] = boxes[i]
        return [self._recon_boxes[k] for k in keys]


def fitted_boxes(flight: _Flight, settings: Any) -> list[tuple[int, int, Any]]:
    """(frame, det_id, box) of every fitted cluster under ``settings``: a `TrackBox`, or
    for None (the fit before: per-frame PCA with the motion heading) a `Box`."""
    from wildlift.annotate.fit import Box, apply_heading, propose_heading
    from wildlift.annotate.track_fit import fit_track

    clusters = flight.clusters()
    by_track: dict[int, list[Any]] = {}
    for c in clusters:
        if settings is not None or c.box is not None:
            by_track.setdefault(c.track_id, []).append(c)
    out = []
    for rows in by_track.values():
        if settings is None:
            rot = np.array([c.box.rotation for c in rows])
            signs, _ = propose_heading(np.array([c.box.center for c in rows]), rot[:, :, 0],
                                       np.array([c.up if c.up is not None else c.box.up
                                                 for c in rows]),
                                       frames=np.array([c.frame for c in rows]))
            rot = apply_heading(rot, signs)
            out += [(c.frame, c.det_id, Box(c.box.center, c.box.dims, R))
                    for c, R in zip(rows, rot, strict=True)]
        else:
            det = {c.frame: c.det_id for c in rows}
            species = flight.classes.get(rows[0].track_id)
            scale = None if flight.scale is None else flight.scale.metres_per_unit
            out += [(b.frame, det[b.frame], b) for b in fit_track(
                rows, settings, species=species, metres_per_unit=scale)]
    return out


def score(flight: _Flight, boxes: list[tuple[int, int, Any]]) -> dict[str, list]:
    """Per box matched to a true animal: species, IoU and yaw error against the truth and
    against the reconstruction, and the heading's cosine with the true front."""
    from wildlift.eval.boxes import heading_dots, true_boxes_in_recon, yaw_error_deg
    from wildlift.geometry import OrientedBoxes
    from wildlift.geometry.iou import iou_3d

    kept = [(f, flight.true_id[(f, d)], getattr(b, "box", b)) for f, d, b in boxes
            if flight.true_id.get((f, d)) is not None]
    confidence = [getattr(b, "confidence", np.nan) for f, d, b in boxes
                  if flight.true_id.get((f, d)) is not None]
    fitted = OrientedBoxes.from_matrices(np.array([b.center for _, _, b in kept]),
                                         np.array([b.dims for _, _, b in kept]),
                                         np.array([b.rotation for _, _, b in kept]))
    true = [true_boxes_in_recon(flight.flight, f, [t], truth=flight.truth) for f, t, _ in kept]
    true = OrientedBoxes(np.concatenate([t.center for t in true]),
                         np.concatenate([t.dims for t in true]),
                         np.concatenate([t.quat_wxyz for t in true]))
    recon = flight.recon_boxes([(f, t) for f, t, _ in kept])
    recon = OrientedBoxes(np.concatenate([r.center for r in recon]),
                          np.concatenate([r.dims for r in recon]),
                          np.concatenate([r.quat_wxyz for r in recon]))
    return {"species": [flight.species[t] for _, t, _ in kept],
            "iou": iou_3d(fitted, true).tolist(),
            "yaw": yaw_error_deg(fitted.rotation, true.rotation).tolist(),
            "iou_recon": iou_3d(fitted, recon).tolist(),
            "yaw_recon": yaw_error_deg(fitted.rotation, recon.rotation).tolist(),
            "dot": heading_dots(fitted.rotation, true.rotation).tolist(),
            "confidence": confidence}


def summarise(scores: list[dict[str, list]]) -> dict[str, dict[str, float]]:
    from wildlift.eval.effort import ACCEPT_IOU, ACCEPT_YAW_DEG

    pooled = {k: np.concatenate([np.asarray(s[k]) for s in scores]) for k in scores[0]}
    out = {}
    for group in [*sorted(set(pooled["species"])), "all"]:
        sel = np.ones(len(pooled["iou"]), bool) if group == "all" else (
            pooled["species"] == group)
        truth = (pooled["iou"][sel] >= ACCEPT_IOU) & (pooled["yaw"][sel] <= ACCEPT_YAW_DEG)
        recon = ((pooled["iou_recon"][sel] >= ACCEPT_IOU)
                 & (pooled["yaw_recon"][sel] <= ACCEPT_YAW_DEG))
        conf = pooled["confidence"][sel]
        auc = None
        if np.isfinite(conf).all() and 0 < recon.mean() < 1:
            from sklearn.metrics import roc_auc_score

            auc = float(roc_auc_score(recon, conf))
        out[group] = {"boxes": int(sel.sum()), "truth": float(truth.mean()),
                      "confidence_auc": auc,
                      "recon": float(recon.mean()),
                      "flips": float(np.mean(pooled["dot"][sel] < 0)),
                      "iou": float(np.median(pooled["iou"][sel])),
                      "iou_recon": float(np.median(pooled["iou_recon"][sel]))}
    return out


def run_scores(work: Path, only: list[str] | None = None) -> dict[str, Any]:
    stores = sorted(p for p in (work / "stores").iterdir() if (p / "done").is_file())
    presets = sorted({p.name.split("-")[0] for p in stores})
    configs = configurations()
    results: dict[str, Any] = {}
    for preset in presets:
        flights = [_Flight(p) for p in stores if p.name.startswith(preset + "-")]
        results[preset] = {}
        for name, settings in configs.items():
            if only and name not in only:
                continue
            began = time.perf_counter()
            results[preset][name] = summarise([score(f, fitted_boxes(f, settings))
                                               for f in flights])
            print(f"{preset} / {name}: {time.perf_counter() - began:.0f} s "
                  f"{results[preset][name]['all']}", flush=True)
        # JSON keys must be str: numpy's str_ species names are not.
        results[preset] = {n: {str(g): v for g, v in r.items()}
                           for n, r in results[preset].items()}
    return results


BEGIN = "<!-- fit_ablation: generated from here -->"
END = "<!-- fit_ablation: generated to here -->"


def markdown(results: dict[str, Any], seeds: str, flights: int) -> str:
    """The ablation tables, one per preset."""
    from wildlift.machine import describe

    lines = [f"Measured by `benchmarks/fit_ablation.py` on held-out flights (every scenario, "
             f"seeds {seeds}, 100 frames each, {flights} flights per preset; never the "
             f"suite's seeds 0 and 1) on {describe()}. Each row switches one option of the "
             "fit (docs/fitting.md §6) against the defaults; the last row is the fit before "
             "this one (per-frame PCA, the motion heading), on the same clusters.", ""]
    for preset, rows in results.items():
        species = [g for g in next(iter(rows.values())) if g != "all"]
        lines += [f"**{preset}**", "",
                  "| fit | acceptable against the reconstruction | "
                  + " | ".join(species) + " | against the truth | heading flips | "
                  "median IoU (reconstruction) | confidence ROC AUC |",
                  "|---|---|" + "---|" * len(species) + "---|---|---|---|"]
        for name, groups in rows.items():
            a = groups["all"]
            auc = "-" if a["confidence_auc"] is None else f"{a['confidence_auc']:.2f}"
            lines.append(f"| {name} | **{100 * a['recon']:.1f} %** | "
                         + " | ".join(f"{100 * groups[g]['recon']:.1f} %" for g in species)
                         + f" | {100 * a['truth']:.1f} % | {100 * a['flips']:.1f} % | "
                         f"{a['iou_recon']:.3f} | {auc} |")
        lines.append("")
    return "\n".join(lines)


def write(path: Path, text: str) -> None:
    """Replace the part of ``path`` between `BEGIN` and `END` by ``text``."""
    old = path.read_text()
    if BEGIN not in old or END not in old:
        raise SystemExit(f"{path}: no {BEGIN} ... {END} markers to write between")
    head, rest = old.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    path.write_text(f"{head}{BEGIN}\n\n{text}\n{END}{tail}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("prepare")
    p.add_argument("work", type=Path)
    p.add_argument("--seeds", default="61,62")
    p.add_argument("--preset", default="realistic")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--workers", type=int, default=2)
    p = sub.add_parser("score")
    p.add_argument("work", type=Path)
    p.add_argument("--only", action="append")
    p = sub.add_parser("write")
    p.add_argument("work", type=Path)
    p.add_argument("--out", type=Path, default=ROOT / "EVALUATION.md")
    args = parser.parse_args()
    if args.command == "score":
        results = run_scores(args.work, args.only)
        kept = args.work / "ablation.json"
        if args.only and kept.is_file():  # rows scored before keep their figures
            old = json.loads(kept.read_text())
            results = {p: {**old.get(p, {}), **rows} for p, rows in results.items()}
            order = list(configurations())
            results = {p: dict(sorted(rows.items(), key=lambda r: order.index(r[0])
                                      if r[0] in order else len(order)))
                       for p, rows in results.items()}
        kept.write_text(json.dumps(results, indent=1))
    elif args.command == "write":
        results = json.loads((args.work / "ablation.json").read_text())
        stores = sorted(p for p in (args.work / "stores").iterdir() if (p / "done").is_file())
        seeds = sorted({json.loads((p / "done").read_text())["seed"] for p in stores})
        per_preset = len(stores) // max(len(results), 1)
        write(args.out, markdown(results, ", ".join(map(str, seeds)), per_preset))
    elif args.command == "prepare":
        prepare(args.work, [int(s) for s in args.seeds.split(",")], args.preset, args.frames,
                args.workers)


if __name__ == "__main__":
    main()
