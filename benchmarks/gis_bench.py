"""The map's accuracy (``wildlift export gis``) against the simulator's truth, with its
ablation; writes its section of EVALUATION.md.

    .venv/bin/python benchmarks/gis_bench.py [--seeds 11,12] [--frames 200] [--suite]

Every scenario of the suite is simulated at the held-out seeds (never the suite's 0 and 1:
the ablation chose the defaults on these) under the ``realistic`` reconstruction preset,
run through the whole pipeline (`wildlift.pipeline.run_video` with the synthetic backends,
as `wildlift run` does), and exported with each placement: each frame's own scale and
gimbal attitude (the default), then each part off in turn (the video's one scale; one
rotation for the video), then with each smoothing of the tracks layer (none, and four
accelerations). The layers are read back with geopandas and scored by
`wildlift.eval.georef`: the geodesic distance from each box (and each line vertex) to its
true animal, and each line's length against the true path's.
``--suite`` adds the suite's own flights (seeds 0 and 1) with the defaults, for reporting.
Two flights at a time in worker processes.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import re
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from store_bench import machine  # noqa: E402

from exporters.gis import export_gis  # noqa: E402
from exporters.source import load_export  # noqa: E402
from wildlift.eval.georef import score_map, score_track_lines  # noqa: E402
from wildlift.geometry.smooth import ACCELERATION  # noqa: E402
from wildlift.pipeline import run_video  # noqa: E402
from wildlift.sim import SCENARIOS, simulate  # noqa: E402

PLACEMENTS = {
    "per-frame scale and attitude (default)": {"scale": "frame", "attitude": "frame"},
    "video scale": {"scale": "video", "attitude": "frame"},
    "video rotation": {"scale": "frame", "attitude": "video"},
    "video scale and rotation": {"scale": "video", "attitude": "video"},
}
DEFAULT = "per-frame scale and attitude (default)"
SMOOTHING = {"raw boxes (no smoothing)": {"smoothing": False}} | {
    f"smoothed, acceleration {a:g}" + (" (default)" if a == ACCELERATION else ""):
    {"acceleration": a} for a in (0.03, 0.1, 0.5, 2.0)}
SMOOTH_DEFAULT = f"smoothed, acceleration {ACCELERATION:g} (default)"


def flight(scenario: str, seed: int, frames: int, work: str, placements: list[str],
           smoothings: list[str]) -> dict:
    began = time.perf_counter()
    root = Path(work) / f"{scenario}-{seed}"
    sim, store = root / "flight", root / "store"
    simulate(sim, scenario, seed, frames=frames, size=(512, 288))
    species = sorted({a["species"] for a in json.loads((sim / "scene.json").read_text())
                      ["animals"]})
    run_video(store, sim / "video.mp4", prompt=species, telemetry=sim / "video.SRT",
              video_id="v", reconstruct="synthetic", reconstruct_options={"input_dir": sim},
              segment="synthetic", segment_options={"input_dir": sim})
    data = load_export(store)
    out, lines = {}, {}
    layers = root / "map"
    for name in placements:
        shutil.rmtree(layers, ignore_errors=True)
        export_gis(data, layers, store, **PLACEMENTS[name])
        scores = score_map(layers / "boxes.parquet", store, "v", sim)
        out[name] = {"error_m": scores.error_m.tolist(),
                     "heading_deg": scores.heading_error_deg.tolist(),
                     "unmatched": scores.unmatched}
    for name in smoothings:
        shutil.rmtree(layers, ignore_errors=True)
        export_gis(data, layers, store, **SMOOTHING[name])
        line = score_track_lines(layers, store, "v", sim)
        lines[name] = {"vertex_m": line.vertex_error_m.tolist(),
                       "ratio": line.length_ratio.tolist()}
    shutil.rmtree(root, ignore_errors=True)
    return {"scenario": scenario, "seed": seed, "placements": out, "lines": lines,
            "seconds": time.perf_counter() - began}


def _row(label: str, errors: list[float], heading: list[float]) -> str:
    e, h = np.asarray(errors), np.asarray(heading)
    return (f"| {label} | {len(e)} | {np.median(e):.2f} | {np.quantile(e, 0.9):.2f} | "
            f"{e.max():.2f} | {np.median(h):.1f} |")


HEADER = ("| | boxes | median m | p90 m | max m | heading error, median deg |\n"
          "|---|---|---|---|---|---|")


def tables(results: list[dict], placements: list[str]) -> str:
    lines = [HEADER]
    for name in placements:
        e = [x for r in results for x in r["placements"][name]["error_m"]]
        h = [x for r in results for x in r["placements"][name]["heading_deg"]]
        lines.append(_row(name, e, h))
    lines += ["", "Per scenario, the default placement:", "", HEADER]
    for scenario in sorted({r["scenario"] for r in results}):
        mine = [r["placements"][DEFAULT] for r in results if r["scenario"] == scenario]
        lines.append(_row(scenario, [x for m in mine for x in m["error_m"]],
                          [x for m in mine for x in m["heading_deg"]]))
    return "\n".join(lines)


LINE_HEADER = ("| | tracks | vertex error, median m | length / true length, median | p10 | "
               "p90 |\n|---|---|---|---|---|---|")


def line_table(results: list[dict], smoothings: list[str]) -> str:
    lines = [LINE_HEADER]
    for name in smoothings:
        v = np.asarray([x for r in results for x in r["lines"][name]["vertex_m"]])
        q = np.asarray([x for r in results for x in r["lines"][name]["ratio"]])
        lines.append(f"| {name} | {len(q)} | {np.median(v):.2f} | {np.median(q):.2f} | "
                     f"{np.quantile(q, 0.1):.2f} | {np.quantile(q, 0.9):.2f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", default="11,12")
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--suite", action="store_true")
    parser.add_argument("--out", type=Path, default=ROOT / "EVALUATION.md")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    scenarios = sorted(SCENARIOS)
    work = tempfile.mkdtemp(prefix="gis-bench-")
    jobs = [(s, seed, list(PLACEMENTS), list(SMOOTHING)) for seed in seeds for s in scenarios]
    if args.suite:
        jobs += [(s, seed, [DEFAULT], [SMOOTH_DEFAULT]) for seed in (0, 1) for s in scenarios]
    with ProcessPoolExecutor(2) as pool:
        done = list(pool.map(flight, *zip(*[(s, seed, args.frames, work, p, m)
                                            for s, seed, p, m in jobs], strict=True)))
    shutil.rmtree(work, ignore_errors=True)
    held = [r for r in done if r["seed"] in seeds]
    text = [f"_{dt.datetime.now(dt.UTC).date().isoformat()}, {machine()}; `benchmarks/gis_bench.py --seeds "
            f"{args.seeds} --frames {args.frames}`; every scenario, 512x288, the realistic "
            "reconstruction preset._", "",
            f"Held-out seeds {args.seeds}: each part of the placement off in turn.", "",
            tables(held, list(PLACEMENTS)), "",
            "The tracks layer: each track's line through its boxes, raw or smoothed "
            "(`wildlift.geometry.smooth`), against the true path through the same frames "
            "(tracks whose animal walked at least 0.5 m):", "",
            line_table(held, list(SMOOTHING))]
    suite = [r for r in done if r["seed"] not in seeds]
    if suite:
        text += ["", "The suite's flights (seeds 0 and 1), the default placement, for "
                 "reporting:", "", tables(suite, [DEFAULT]), "",
                 line_table(suite, [SMOOTH_DEFAULT])]
    section = "\n".join(text)
    print(section)
    path = args.out
    old = path.read_text()
    begin, end = "<!-- begin: gis -->", "<!-- end: gis -->"
    block = f"{begin}\n{section}\n{end}"
    pattern = re.compile(f"{re.escape(begin)}.*?{re.escape(end)}", re.S)
    new, found = pattern.subn(lambda _: block, old, count=1)
    path.write_text(new if found else f"{old.rstrip()}\n\n### (d) The map: ground positions "
                    f"against the truth\n\n{block}\n")


if __name__ == "__main__":
    main()
