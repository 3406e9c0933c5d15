"""WildLIFT-V benchmarks: occlusion speed (ours vs trimesh vs a per-ray loop, against the
paper's bound), viewpoint classification against the simulator's truth per species,
occlusion error against the renderer's own measurement, and the time of the report against
the report as it was before (`REPORT_BASELINE`); writes its section of BENCHMARKS.md.
Run: .venv/bin/python benchmarks/viewpoint_bench.py [SCENARIO ...], or with --report-only
to print the report timing alone (BENCHMARKS.md untouched).

Each flight (seed 0, 512x288, the suite's 200 frames) runs through the whole pipeline
(`annotate_bench.pipeline`: ingest with the SRT, the `synthetic` reconstruction and
segmentation, lifting, tracking, `fit_video`), then `compute_viewpoints` with the defaults;
two flights at a time in worker processes. The occlusion and report timings run
afterwards, alone.
"""

from __future__ import annotations

import datetime as dt
import multiprocessing
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.stats import mannwhitneyu

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import occlusion_bench  # noqa: E402
from annotate_bench import pipeline  # noqa: E402
from store_bench import cpu_model, write_section  # noqa: E402

from wildlift import service as store_service  # noqa: E402
from wildlift.eval.viewpoints import score_against_truth, true_box_occlusion  # noqa: E402
from wildlift.viewpoint.report import default_workers  # noqa: E402
from wildlift.viewpoint.service import compute_viewpoints  # noqa: E402
from wildlift.viewpoint.visibility import VIEW_FACES  # noqa: E402

DEFAULT = ("zebra-herd", "elephant-group", "giraffe-trees", "mixed")
PAPER_ACCURACY = {"rhino": 0.95, "elephant": 0.91, "zebra": 0.86}
THRESHOLD = 0.1  # the paper's, on both sides
REPORT_BASELINE = "7d21301"
"""The last commit before the report was rewritten for its readers and for speed."""
REPORT_SCENARIO, REPORT_FRAMES, REPORT_REPEATS = "mixed", 40, 3


def flight_scores(scenario: str, seed: int, frames: int, work: str) -> dict:
    began = time.perf_counter()
    flight, store, _ = pipeline(scenario, seed, frames, Path(work))
    start = time.perf_counter()
    run = compute_viewpoints(store, "v")
    viewpoint_s = time.perf_counter() - start
    scores = score_against_truth(store, "v", flight)
    with store_service.open_for_reading(store) as opened:
        boxes = opened.query("SELECT count(*) AS n FROM boxes").to_pylist()[0]["n"]
    decisions: dict[str, list] = {}
    for sp, face, visible, true_cos, cos in zip(scores.species, scores.face, scores.visible,
                                                scores.true_cos, scores.cos_view, strict=True):
        decisions.setdefault(str(sp), []).append((bool(visible), float(true_cos), float(cos),
                                                  str(face)))
    occlusion = {"ours": scores.occlusion.ours.tolist(), "truth": scores.occlusion.truth.tolist()}
    pairs = true_box_occlusion(flight)
    true_boxes = {k: getattr(pairs, k).tolist() for k in ("ours", "truth", "e_ours", "e_truth")}
    shutil.rmtree(flight, ignore_errors=True)
    shutil.rmtree(store, ignore_errors=True)
    return {"scenario": scenario, "decisions": decisions, "pipeline_occlusion": occlusion,
            "true_box_occlusion": true_boxes,
            "unmatched": scores.unmatched, "boxes": boxes, "frames": run.n_frames, "tracks": run.n_tracks,
            "viewpoint_s": viewpoint_s, "seconds": time.perf_counter() - began}


def _baseline_package(work: Path) -> Path:
    """A folder holding ``baseline_report``: REPORT_BASELINE's report.py and plots.py from
    git, its report's import of plots pointed at the old plots; everything else they import
    is today's, the same for both versions."""
    package = work / "baseline" / "baseline_report"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    for name in ("report", "plots"):
        text = subprocess.run(
            ["git", "show", f"{REPORT_BASELINE}:wildlift/viewpoint/{name}.py"], cwd=ROOT,
            check=True, capture_output=True, text=True).stdout
        old_import = "from wildlift.viewpoint import plots"
        if name == "report":
            if text.count(old_import) != 1:
                raise RuntimeError(f"{REPORT_BASELINE}'s report.py no longer imports plots "
                                   "as expected")
            text = text.replace(old_import, "from baseline_report import plots")
        (package / f"{name}.py").write_text(text)
    return package.parent


# One report in a fresh process, as `wildlift viewpoints --report` draws it: the imports
# are left out of the time, the first drawing's font loading is in it (for every version).
_ONE_REPORT = """
import resource, sys, time
from pathlib import Path
store, out, version, baseline = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], sys.argv[4]
if version == "baseline":
    sys.path.insert(0, baseline)
    from baseline_report.report import write_report
    options = {}
else:
    from wildlift.viewpoint.report import write_report
    options = {"workers": 1} if version == "ours, in this process" else {}
cpu = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
start = time.perf_counter()
write_report(store, "v", out, **options)
wall = time.perf_counter() - start
used = sum(resource.getrusage(w).ru_utime + resource.getrusage(w).ru_stime
           - c.ru_utime - c.ru_stime for w, c in zip((resource.RUSAGE_SELF,
                                                      resource.RUSAGE_CHILDREN), cpu))
print(wall, used)
"""
REPORT_VERSIONS = ("baseline", "ours, in this process", "ours")


def report_timing(work: Path) -> dict:
    """Seconds (wall and CPU, worker processes included) of the report of one simulated
    flight: the baseline's, ours drawn in its own process (``workers=1``) and ours as the
    CLI draws it (default workers); each in a fresh process, interleaved, the order
    rotating; medians of REPORT_REPEATS."""
    _, store, _ = pipeline(REPORT_SCENARIO, 0, REPORT_FRAMES, work)
    compute_viewpoints(store, "v")
    with store_service.open_for_reading(store) as opened:
        tracks = opened.query("SELECT count(*) AS n FROM coverage").to_pylist()[0]["n"]
    baseline = _baseline_package(work)
    wall: dict[str, list[float]] = {v: [] for v in REPORT_VERSIONS}
    cpu: dict[str, list[float]] = {v: [] for v in REPORT_VERSIONS}
    files: dict[str, tuple[int, int, int]] = {}
    for k in range(REPORT_REPEATS):
        for i in range(len(REPORT_VERSIONS)):
            version = REPORT_VERSIONS[(i + k) % len(REPORT_VERSIONS)]
            out = work / f"report-{REPORT_VERSIONS.index(version)}-{k}"
            done = subprocess.run([sys.executable, "-c", _ONE_REPORT, str(store), str(out),
                                   version, str(baseline)], cwd=ROOT, check=True,
                                  capture_output=True, text=True)
            seconds, used = map(float, done.stdout.split())
            wall[version].append(seconds)
            cpu[version].append(used)
            listing = list(out.iterdir())
            files[version] = (sum(p.suffix == ".png" for p in listing),
                              sum(p.suffix == ".pdf" for p in listing),
                              sum(p.stat().st_size for p in listing))
    median = {v: statistics.median(s) for v, s in wall.items()}
    return {"tracks": tracks, "frames": REPORT_FRAMES, "wall": wall, "cpu": cpu,
            "median": median, "cpu_median": {v: statistics.median(s) for v, s in cpu.items()},
            "files": files, "workers": default_workers()}


def _report_rows(rep: dict) -> list[str]:
    base = rep["median"]["baseline"]
    names = {"baseline": f"baseline ({REPORT_BASELINE})",
             "ours, in this process": "ours, drawn in its own process (`workers=1`)",
             "ours": f"**ours, {rep['workers']} processes (the default here: this one and "
                     f"{rep['workers'] - 1} spawned)**"}
    rows = []
    for version in REPORT_VERSIONS:
        runs = ", ".join(f"{s:.1f}" for s in rep["wall"][version])
        pngs, pdfs, size = rep["files"][version]
        rows.append(f"| {names[version]} | **{rep['median'][version]:.1f}** ({runs}) | "
                    f"{base / rep['median'][version]:.1f}x | "
                    f"{rep['cpu_median'][version]:.1f} | {pngs}, {pdfs} | {size / 2**20:.1f} |")
    return rows


def _auc(scores: np.ndarray, labels: np.ndarray) -> float | None:
    if labels.all() or not labels.any():
        return None
    u = mannwhitneyu(scores[labels], scores[~labels]).statistic
    return float(u / (labels.sum() * (~labels).sum()))


def _classification_row(name: str, decisions: list, threshold: float = THRESHOLD) -> str:
    ours = np.array([d[0] for d in decisions])
    truth = np.array([d[1] for d in decisions]) > threshold
    cos = np.array([d[2] for d in decisions])
    acc = float(np.mean(ours == truth))
    tp = np.sum(ours & truth)
    precision = tp / max(ours.sum(), 1)
    recall = tp / max(truth.sum(), 1)
    auc = _auc(cos, truth)
    paper = PAPER_ACCURACY.get(name)
    return (f"| {name} | {len(decisions)} | **{acc:.3f}** | {precision:.3f} | {recall:.3f} | "
            f"{'n/a' if auc is None else f'{auc:.3f}'} | "
            f"{'n/a' if paper is None else f'{paper:.2f}'} |")


def main(names: list[str]) -> None:
    began = time.perf_counter()
    from wildlift.sim import SUITE

    entries = [e for e in SUITE if e.scenario in names and e.seed == 0]
    work = Path(tempfile.mkdtemp(prefix="wildlift-viewpoint-bench-"))
    results = []
    try:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max(1, min(2, os.cpu_count() or 1)), mp_context=context) as pool:
            futures = [pool.submit(flight_scores, e.scenario, e.seed, e.frames, str(work))
                       for e in entries]
            for future in futures:
                results.append(future.result())
                print(results[-1]["scenario"], f"{results[-1]['seconds']:.0f} s", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    time.sleep(20)  # let the workers' load fade before timing
    load = os.getloadavg()[0]
    occ = occlusion_bench.run()
    print("occlusion", occ, flush=True)
    report_load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="wildlift-report-bench-") as scratch:
        rep = report_timing(Path(scratch))
    print("report", rep, flush=True)

    by_species: dict[str, list] = {}
    for r in results:
        for sp, ds in r["decisions"].items():
            by_species.setdefault(sp, []).extend(ds)
    class_rows = [_classification_row(sp, ds) for sp, ds in sorted(by_species.items())]
    everything = [d for ds in by_species.values() for d in ds]
    class_rows.append(_classification_row("**all**", everything))
    facing_row = _classification_row("all, truth = facing at all (n . v > 0)", everything, 0.0)
    per_face = []
    for face in VIEW_FACES:
        ds = [d for d in everything if d[3] == face]
        per_face.append(f"{face} {np.mean([d[0] == (d[1] > THRESHOLD) for d in ds]):.3f}")

    def mae(a: list[float], b: list[float], digits: int = 1) -> str:
        if not a:
            return "n/a"
        return f"{np.mean(np.abs(np.array(a) - np.array(b))):.{digits}f}"

    occ_rows = []
    for r in results:
        t, p = r["true_box_occlusion"], r["pipeline_occlusion"]
        occ_rows.append(
            f"| {r['scenario']} | {len(t['ours'])} | {np.mean(np.array(t['truth']) > 0):.1%} | "
            f"**{mae(t['ours'], t['truth'])}** | "
            f"{np.mean(np.array(t['ours']) - np.array(t['truth'])):+.1f} | "
            f"{mae(t['e_ours'], t['e_truth'], 3)} | {len(p['ours'])} | **{mae(p['ours'], p['truth'])}** |")
    stage_rows = [f"| {r['scenario']} | {r['tracks']} | {r['frames']} | {r['boxes']} | "
                  f"{r['viewpoint_s']:.2f} | {1e3 * r['viewpoint_s'] / r['frames']:.1f} |"
                  for r in results]
    report_rows = _report_rows(rep)
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    text = f"""## Viewpoints (WildLIFT-V): occlusion speed, viewpoint classification, occlusion error

Run with `.venv/bin/python benchmarks/viewpoint_bench.py` (about
{(time.perf_counter() - began) / 60:.0f} minutes); it rewrites this section. Machine:
{cpu_model()}, {os.cpu_count()} cores; numpy {np.__version__}, trimesh {occ["trimesh"]};
1-minute load average {load:.1f} before the occlusion timing. Date: {when}.

### Occlusion speed

`benchmarks/occlusion_bench.py`: {occ["frames"]} random herds of 7 zebra-sized boxes, an eye
30 m away and 20 m up, every face but the bottom on an 8 x 8 grid ({occ["rays_per_frame"]}
rays a frame, {occ["occluded_share"]:.1%} of the samples hidden). The three run interleaved
per frame on the same rays; medians (best):

| implementation | ms per frame | vs ours | samples answered differently |
|---|---|---|---|
| ours, `face_occlusion` (vectorised slabs, broad phase) | **{occ["ours_median_ms"]:.2f}** ({occ["ours_best_ms"]:.2f}) | 1x | |
| trimesh ray-triangle on the other boxes' meshes | {occ["trimesh_median_ms"]:.1f} ({occ["trimesh_best_ms"]:.1f}) | {occ["trimesh_over_ours_median"]:.0f}x ({occ["trimesh_over_ours_best"]:.0f}x) | {occ["disagree_share_trimesh"]:.4%} |
| per-ray Python loop with a slab test | {occ["loop_median_ms"]:.1f} ({occ["loop_best_ms"]:.1f}) | {occ["loop_over_ours_median"]:.0f}x ({occ["loop_over_ours_best"]:.0f}x) | {occ["disagree_share_loop"]:.4%} |

Goal: under 1 ms per frame, 100x better than the paper's bound of 0.1 s per frame:
ours is {100.0 / occ["ours_median_ms"]:.0f}x under the bound at the median.

### Viewpoint classification against the truth

Each (frame, track, face) decision of `face_visibility` (visible: n . v_hat > 0.1, the
paper's threshold, on the fitted box with the automatic face labels: front = the proposed
heading) against the same rule on the true box (`ground_truth/faces.parquet` `cos_view`
> 0.1), the track matched to its true animal by mask overlap: what is left is the error of
the fitted box and its labels. The paper's figures are against human labels on real
footage (512 decisions). AUC ranks the decisions by our n . v_hat.

| species | decisions | accuracy | precision | recall | AUC | paper |
|---|---|---|---|---|---|---|
{chr(10).join(class_rows)}
{facing_row}

By face: {", ".join(per_face)}. A heading flip turns front into back and left into
right, and a box whose length lies along the true width (BENCHMARKS "annotate",
swapped) turns the flanks into the ends: the fit's errors carry over face for face.

### Occlusion against the renderer

The renderer casts the same 8 x 8 rays per face against the animals' real bodies
(ellipsoids) and records the share hidden (`faces.parquet` `occluded_by_animals`).
**True boxes**: our ray-vs-box occlusion on the true boxes, for the facing, fully
in-frame faces of visible animals: the error of standing a box in for the body (a box is
larger than the body, so the bias is positive). **Pipeline**: our occlusion on the fitted
boxes against the renderer's for the matched animal and face, where both call the face
visible. MAE in percentage points; E is the effective visibility V (1 - O / 100).

| scenario | faces (true boxes) | share occluded (truth) | MAE, true boxes | bias | E MAE | faces (pipeline) | MAE, pipeline |
|---|---|---|---|---|---|---|---|
{chr(10).join(occ_rows)}

### Stage time

`compute_viewpoints` (reading the views, scoring, occlusion, aggregates, the append and
the projection):

| scenario | tracks | frames | boxes | seconds | ms per frame |
|---|---|---|---|---|---|
{chr(10).join(stage_rows)}

### Report time

`write_report` (what `wildlift viewpoints --report` adds) for a {rep["frames"]}-frame
simulated flight (`{REPORT_SCENARIO}`, seed 0, 512x288, {rep["tracks"]} tracks: per track a
filmstrip, a quality heatmap, the unfolded box and a coverage pie, plus the occlusion
heatmap, each as PNG and PDF, and the page). Each report is drawn in a fresh Python
process, as the CLI draws it (the imports are not timed; the first drawing's font loading
is); the three versions alternate, the order rotating, {REPORT_REPEATS} reports each;
medians, all runs in brackets. The baseline is `wildlift/viewpoint/report.py` and
`plots.py` of commit {REPORT_BASELINE} (the report before it defined its terms, said where
to fly next and was made faster), taken from git into a package of their own; everything
they import is today's code, the same for all three. CPU: the process and its helpers
together (the helpers' imports included). 1-minute load average {report_load:.1f} before
this timing.

| version | seconds | vs baseline | CPU seconds | files (PNG, PDF) | MiB |
|---|---|---|---|---|---|
{chr(10).join(report_rows)}

Goal: the report of a 40-frame flight in at most 10 s on this machine. Where the time went
in the baseline (cProfile): two full matplotlib draws per picture (PNG, then PDF), each
solving the constrained layout again, one axes per exemplar crop (25 to a filmstrip), and
matplotlib resampling every crop and heatmap for the PDF. Now: layouts fixed in inches,
all crops of a filmstrip in one axes, resampled once to the pixels they cover and drawn
unsampled (heatmap cells too), each exemplar frame drawn once per track, and the pictures
shared between this process and spawned helpers that start while the store is read.
"""
    write_section("viewpoint", text)
    print(text)


if __name__ == "__main__":
    if sys.argv[1:] == ["--report-only"]:
        with tempfile.TemporaryDirectory(prefix="wildlift-report-bench-") as scratch:
            print("\n".join(_report_rows(report_timing(Path(scratch)))))
    else:
        main(sys.argv[1:] or list(DEFAULT))
