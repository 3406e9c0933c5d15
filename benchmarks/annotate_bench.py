"""WildLIFT-A benchmarks: box fitting time, edit latency on a 10,000-frame track, and the
automatic boxes' heading flips and 3D IoU against the simulator's truth; writes its
section of BENCHMARKS.md. Run: .venv/bin/python benchmarks/annotate_bench.py [SCENARIO ...]

Each flight (seed 0, 512x288, the suite's 200 frames) is simulated, ingested with its
SRT, reconstructed and segmented by the emulators (``synthetic`` backends, seed 0),
lifted and tracked with the defaults, then boxed by ``fit_video``; the flights run two at
a time in worker processes. The timings (fit and edits) run afterwards, alone.
"""

from __future__ import annotations

import datetime as dt
import json
import multiprocessing
import os
import shutil
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from store_bench import cpu_model, write_section  # noqa: E402

from store import AppendBatch, Store  # noqa: E402
from wildlift import service as store_service  # noqa: E402
from wildlift.annotate import service as annotate  # noqa: E402
from wildlift.annotate.fit import fit_obb  # noqa: E402
from wildlift.eval.boxes import raw_fits, score_video, synthetic_reconstruction_truth  # noqa: E402
from wildlift.events import (  # noqa: E402
    BoxesFitted,
    BoxReviewed,
    BoxSet,
    FacesLabelled,
    KeyframeSet,
    track_stream,
    video_stream,
)
from wildlift.geometry import axis_angle_to_matrix, matrix_to_quat  # noqa: E402
from wildlift.registry import schema_registry  # noqa: E402
from wildlift.rt import service  # noqa: E402
from wildlift.rt.backends import reconstruction_backend, segmentation_backend  # noqa: E402
from wildlift.sim import PRESETS, SUITE, SimOptions, simulate  # noqa: E402
from wildlift.views import projectors  # noqa: E402
from wildlift.views.annotate import AnnotateProjector  # noqa: E402

DEFAULT = ("zebra-crossing", "elephant-group", "giraffe-trees", "mixed")
SIZE = (512, 288)
TIMED_FLIGHT = "mixed"
TRACK_FRAMES = 10_000
IOU_GOAL = 0.5


# --- flights: pipeline and scoring (worker processes) --------------------------------------


def pipeline(scenario: str, seed: int, frames: int, work: Path) -> tuple[Path, Path, float]:
    """Simulate and run the whole stage into a fresh store; returns (flight, store,
    fit_video seconds)."""
    flight = work / f"{scenario}-{seed}"
    store = work / f"store-{scenario}-{seed}"
    # The harsh preset, under which the figures in BENCHMARKS.md were measured; the
    # evaluation under each preset is EVALUATION.md's.
    simulate(flight, scenario, seed, frames=frames, size=SIZE,
             options=SimOptions(reconstruction=PRESETS["harsh"]))
    store_service.init_store(store)
    species = sorted({a["species"] for a in
                      json.loads((flight / "scene.json").read_text())["animals"]})
    service.ingest(store, flight / "video.mp4", telemetry=flight / "video.SRT",
                   prompt=species, video_id="v")
    service.reconstruct(store, "v", reconstruction_backend("synthetic", input_dir=flight))
    service.segment(store, "v", segmentation_backend("synthetic", input_dir=flight))
    service.track_video(store, "v")
    start = time.perf_counter()
    annotate.fit_video(store, "v")
    return flight, store, time.perf_counter() - start


def flight_scores(scenario: str, seed: int, frames: int, work: str, keep: bool) -> dict:
    began = time.perf_counter()
    flight, store, _ = pipeline(scenario, seed, frames, Path(work))
    scores = score_video(store, "v", flight, truth=synthetic_reconstruction_truth(flight))
    with store_service.open_for_reading(store) as opened:
        counts = opened.query("SELECT count(*) FILTER (WHERE track_id IS NOT NULL AND dropped "
                              "IS NULL) AS tracked, count(*) AS detections FROM detections "
                              "WHERE video_id = 'v'").to_pylist()[0]
        n_boxes = opened.query("SELECT count(*) AS n FROM boxes WHERE video_id = 'v'"
                               ).to_pylist()[0]["n"]
    if not keep:
        shutil.rmtree(flight, ignore_errors=True)
        shutil.rmtree(store, ignore_errors=True)
    return {"scenario": scenario, "iou": scores.iou.tolist(), "dot_raw": scores.dot_raw.tolist(),
            "dot_fitted": scores.dot_fitted.tolist(), "purity": scores.purity.tolist(),
            "range_m": scores.range_m.tolist(),
            "unmatched": scores.unmatched, "boxes": n_boxes, **counts,
            "flight": str(flight), "store": str(store), "seconds": time.perf_counter() - began}


# --- fit time (main process, alone) --------------------------------------------------------


def bench_fit(flight: Path, store: Path) -> dict:
    clusters = [r for r in raw_fits(store, "v") if r.box is not None]
    per_box = []
    for r in clusters:
        reps = []
        for _ in range(5):
            start = time.perf_counter()
            fit_obb(r.points_world, r.up)
            reps.append(time.perf_counter() - start)
        per_box.append(min(reps))
    walls = []
    for _ in range(2):
        start = time.perf_counter()
        result = annotate.fit_video(store, "v")
        walls.append(time.perf_counter() - start)
    points = [len(r.points_world) for r in clusters]
    return {"boxes": len(clusters), "median_ms": 1e3 * statistics.median(per_box),
            "p95_ms": 1e3 * float(np.percentile(per_box, 95)),
            "points_median": statistics.median(points), "points_max": max(points),
            "fit_video_s": min(walls), "fit_video_boxes": result.n_boxes,
            "fit_video_ms_per_box": 1e3 * min(walls) / result.n_boxes}


# --- edit latency on a 10,000-frame track ---------------------------------------------------


class TimedAnnotate(AnnotateProjector):
    """The annotate projector, timing its own `apply` (same name and version: no rebuild)."""

    def __init__(self) -> None:
        self.seconds: list[float] = []

    def apply(self, con, events) -> None:  # noqa: ANN001 (the Projector signature)
        start = time.perf_counter()
        super().apply(con, events)
        self.seconds.append(time.perf_counter() - start)


def _fitted(track: int) -> BoxesFitted:
    boxes = []
    for f in range(TRACK_FRAMES):
        R = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), 0.001 * f)
        boxes.append({"frame": f, "center": [0.05 * f, 3.0 * track, 1.0],
                      "dims": [2.5, 0.7, 1.4], "quat": matrix_to_quat(R).tolist(),
                      "heading_confidence": 0.9, "n_points": 300})
    return BoxesFitted(video_id="v", run_id="fit-bench", track_run_id="track-bench",
                       track_id=track, up="gimbal", boxes=boxes)


def _long_track_store(path: Path) -> None:
    store_service.init_store(path)
    with store_service.open_store(path) as opened:
        for track in (1, 2):
            opened.append(video_stream("v"), [_fitted(track).to_new_event(actor="pipeline:fit@0")])


def edit_plan(seed: int = 0) -> list[tuple[str, int, dict]]:
    """200 edits of track 1: (kind, frame, arguments)."""
    rng = np.random.default_rng(seed)
    keys = [250 + 500 * i for i in range(20)]
    plan: list[tuple[str, int, dict]] = []
    for f in rng.choice(TRACK_FRAMES, 60, replace=False):
        plan.append(("set_box", int(f), {"center": [float(f) * 0.05, 0.5, 1.0]}))
    for f in keys:
        plan.append(("keyframe full", f, {"mode": "full"}))
    between = [f for f in rng.choice(np.arange(keys[0] + 1, keys[-1]), 80, replace=False)
               if f not in keys][:60]
    for f in between:
        plan.append(("set_box between keyframes", int(f),
                     {"center": [float(f) * 0.05, -0.5, 1.0]}))
    for f in keys:
        plan.append(("set_box at a keyframe", f, {"center": [float(f) * 0.05, 0.25, 1.2]}))
    for i, f in enumerate(rng.choice(TRACK_FRAMES, 10, replace=False)):
        front, left = ("-x", "-y") if i % 2 == 0 else ("+x", "+y")
        plan.append(("label_faces", int(f), {"front": front, "top": "+z", "left": left}))
    for i, f in enumerate(rng.choice(TRACK_FRAMES, 30, replace=False)):
        plan.append(("review", int(f), {"verdict": "rejected" if i % 5 == 0 else "accepted"}))
    return plan


def _call(path: Path, kind: str, frame: int, args: dict) -> None:
    if kind.startswith("set_box"):
        annotate.set_box(path, "v", 1, frame, center=args["center"])
    elif kind.startswith("keyframe"):
        annotate.keyframe(path, "v", 1, frame, args["mode"])
    elif kind == "label_faces":
        annotate.label_faces(path, "v", 1, frame, **args)
    else:
        annotate.review(path, "v", 1, frame, args["verdict"])


def _reflected(opened: Store, kind: str, frame: int, args: dict) -> bool:
    """Read the changed row and say whether it shows the edit."""
    if kind == "label_faces":
        row = opened.query("SELECT front, \"left\" FROM face_labels WHERE video_id = 'v' AND "
                           "track_id = 1 AND frame = ?", [frame]).to_pylist()
        return bool(row) and (row[0]["front"], row[0]["left"]) == (args["front"], args["left"])
    row = opened.query("SELECT cx, cy, cz, keyframe, reviewed FROM boxes WHERE video_id = 'v' "
                       "AND track_id = 1 AND frame = ?", [frame]).to_pylist()
    if not row:
        return False
    r = row[0]
    if kind.startswith("set_box"):
        return [r["cx"], r["cy"], r["cz"]] == args["center"]
    if kind.startswith("keyframe"):
        return r["keyframe"] == args["mode"]
    return r["reviewed"] == args["verdict"]


def _event(opened: Store, kind: str, frame: int, args: dict):  # noqa: ANN202
    if kind.startswith("set_box"):
        r = opened.query("SELECT l, w, h, qw, qx, qy, qz FROM boxes WHERE video_id = 'v' AND "
                         "track_id = 1 AND frame = ?", [frame]).to_pylist()[0]
        return BoxSet(video_id="v", track_id=1, frame=frame, center=args["center"],
                      dims=[r["l"], r["w"], r["h"]], quat=[r["qw"], r["qx"], r["qy"], r["qz"]],
                      source="edited")
    if kind.startswith("keyframe"):
        return KeyframeSet(video_id="v", track_id=1, frame=frame, mode=args["mode"])
    if kind == "label_faces":
        return FacesLabelled(video_id="v", track_id=1, frame=frame, **args)
    return BoxReviewed(video_id="v", track_id=1, frame=frame, verdict=args["verdict"])


def bench_edits(work: Path) -> dict:
    plan = edit_plan()
    # 1. Through the service, as the CLI and the server do: call, then read the row.
    service_path = work / "edits-service"
    _long_track_store(service_path)
    call_ms: dict[str, list[float]] = {}
    total_ms: dict[str, list[float]] = {}
    for kind, frame, args in plan:
        start = time.perf_counter()
        _call(service_path, kind, frame, args)
        called = time.perf_counter()
        with store_service.open_for_reading(service_path) as opened:
            ok = _reflected(opened, kind, frame, args)
        end = time.perf_counter()
        if not ok:
            raise AssertionError(f"{kind} at {frame} is not in the views after the read")
        call_ms.setdefault(kind, []).append(1e3 * (called - start))
        total_ms.setdefault(kind, []).append(1e3 * (end - start))
    with store_service.open_for_reading(service_path) as opened:
        other = opened.query("SELECT count(*) AS n, max(last_position) AS p FROM boxes WHERE "
                             "track_id = 2").to_pylist()[0]
    # 2. On one open store: append the same events, catch up, time the projector alone.
    open_path = work / "edits-open"
    _long_track_store(open_path)
    timed = TimedAnnotate()
    views = [timed if p.name == "annotate" else p for p in projectors()]
    apply_ms: dict[str, list[float]] = {}
    annotate_ms: dict[str, list[float]] = {}
    opened = Store.open(open_path, schema_registry(), projectors=views,
                        default_actor="user:bench")
    try:
        for kind, frame, args in plan:
            event = _event(opened, kind, frame, args)
            timed.seconds.clear()
            start = time.perf_counter()
            opened.append_batches([AppendBatch(stream_id=track_stream("v", 1),
                                               events=[event.to_new_event(actor="user:bench")])])
            opened.catch_up()
            apply_ms.setdefault(kind, []).append(1e3 * (time.perf_counter() - start))
            annotate_ms.setdefault(kind, []).append(1e3 * sum(timed.seconds))
            if not _reflected(opened, kind, frame, args):
                raise AssertionError(f"{kind} at {frame} is not in the views after catch-up")
        same = opened.query("SELECT count(*) AS n FROM boxes").to_pylist()[0]["n"]
        start = time.perf_counter()
        opened.rebuild("annotate")  # one run: it takes seconds, far above the noise
        rebuild_s = time.perf_counter() - start
        events = opened.head_position()
    finally:
        opened.close()
    return {"call": call_ms, "total": total_ms, "apply": apply_ms, "annotate": annotate_ms,
            "rebuild_s": rebuild_s, "rebuild_events": events,
            "track2_rows": other["n"], "track2_last_position": other["p"], "boxes_rows": same}


# --- report --------------------------------------------------------------------------------


def _pct(values: list[float]) -> tuple[float, float, float]:
    a = np.asarray(values)
    return float(np.percentile(a, 50)), float(np.percentile(a, 95)), float(a.max())


def _flight_row(name: str, r: dict) -> str:
    iou = np.asarray(r["iou"])
    raw, fitted = np.asarray(r["dot_raw"]), np.asarray(r["dot_fitted"])
    swapped = np.mean(np.abs(fitted) < np.cos(np.pi / 4))
    return (f"| {name} | {len(iou)} | {np.mean(raw < 0):.1%} | **{np.mean(fitted < 0):.1%}** | "
            f"{swapped:.1%} | **{np.mean(iou >= IOU_GOAL):.1%}** | {np.mean(iou >= 0.25):.1%} | "
            f"{np.median(iou):.2f} | {np.median(r['purity']):.2f} | {np.median(r['range_m']):.0f} |")


def main(names: list[str]) -> None:
    began = time.perf_counter()
    entries = [e for e in SUITE if e.scenario in names and e.seed == 0]
    work = Path(tempfile.mkdtemp(prefix="wildlift-annotate-bench-"))
    results: dict[str, dict] = {}
    try:
        context = multiprocessing.get_context("spawn")
        workers = max(1, min(2, os.cpu_count() or 1, len(entries)))
        with ProcessPoolExecutor(workers, mp_context=context) as pool:
            futures = {e.scenario: pool.submit(flight_scores, e.scenario, e.seed, e.frames,
                                               str(work), e.scenario == TIMED_FLIGHT)
                       for e in entries}
            for name, future in futures.items():
                results[name] = future.result()
                print(name, f"{results[name]['seconds']:.0f} s", flush=True)
        timed = results.get(TIMED_FLIGHT) or next(iter(results.values()))
        if TIMED_FLIGHT not in results:  # the timed flight was not asked for: run it here
            flight, store, _ = pipeline(timed["scenario"], 0, 200, work)
        else:
            flight, store = Path(timed["flight"]), Path(timed["store"])
        fit = bench_fit(flight, store)
        print("fit", fit, flush=True)
        edits = bench_edits(work)
        print("edits rebuild", edits["rebuild_s"], flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    all_rows = {k: [v for r in results.values() for v in r[k]]
                for k in ("iou", "dot_raw", "dot_fitted", "purity", "range_m")}
    flight_rows = [_flight_row(name, r) for name, r in results.items()]
    flight_rows.append(_flight_row("**all**", all_rows))
    coverage = ", ".join(f"{name} {r['boxes']} / {r['tracked']} ({r['unmatched']} unmatched)"
                         for name, r in results.items())
    kinds = list(edits["total"])
    edit_rows = []
    for kind in kinds:
        t, c, a, p = (_pct(edits[k][kind]) for k in ("total", "call", "apply", "annotate"))
        edit_rows.append(f"| {kind} | {len(edits['total'][kind])} | {c[0]:.0f} / {c[1]:.0f} | "
                         f"**{t[0]:.0f} / {t[1]:.0f}** / {t[2]:.0f} | {a[0]:.1f} / {a[1]:.1f} | "
                         f"{p[0]:.1f} / {p[1]:.1f} / {p[2]:.1f} |")
    everything = [v for kind in kinds for v in edits["total"][kind]]
    applied = [v for kind in kinds for v in edits["apply"][kind]]
    worst_apply = max(kinds, key=lambda k: _pct(edits["apply"][k])[1])
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    frames = entries[0].frames if entries else 0
    text = f"""## Annotation (WildLIFT-A): fitting, edit latency, heading and IoU on the simulator

Run with `.venv/bin/python benchmarks/annotate_bench.py` (about
{(time.perf_counter() - began) / 60:.0f} minutes); it rewrites this section. Machine:
{cpu_model()}, {os.cpu_count()} cores. Date: {when}.

Flights: suite scenarios with seed 0 at {SIZE[0]}x{SIZE[1]}, {frames} frames, through
ingest (with the SRT), the `synthetic` reconstruction (the `harsh` preset) and segmentation backends (seed 0),
lifting and tracking with the defaults, then `fit_video` (vertical from the gimbal,
masked depth median of 5 pixels).

### Fit time

`fit_obb` on the {fit["boxes"]} lifted clusters of the {timed["scenario"]} flight
(median {fit["points_median"]:.0f} points, at most {fit["points_max"]:,}; each timed
as the best of 5): **median {fit["median_ms"]:.2f} ms per box**, p95 {fit["p95_ms"]:.2f} ms.
The whole `fit_video` (reading the views, loading each frame's depth, lifting, fitting,
the heading proposal, the append and the projection) takes {fit["fit_video_s"]:.1f} s for
{fit["fit_video_boxes"]} boxes, **{fit["fit_video_ms_per_box"]:.1f} ms per box**: the fit
itself is a small share; loading and lifting dominate.

### Edit latency on a 10,000-frame track

A store holds two fitted tracks of {TRACK_FRAMES:,} frames each (one `BoxesFitted` event
each); 200 edits of track 1 follow, in this order: set_box at 60 random frames, 20 full
keyframes 500 frames apart, set_box at 60 frames between them (explicit boxes inside
interpolated spans), set_box at the 20 keyframes (each re-interpolates the ~1,000 frames
to its neighbouring keyframes), label_faces at 10 random frames (the first relabels the
whole track, later ones the span to their labelled neighbours), review at 30 frames.

- **service + read**: the `wildlift.annotate.service` call (which reads the current box
  and appends, the views folded in the append's transaction; closing the store rewrites
  the `views/` tables the edit changed, for other processes), then `open_for_reading(...).query(...)` of the changed
  `boxes` / `face_labels` row, checked to show the edit. This is what a CLI edit costs.
- **append + catch-up**: the same event appended to one store that stays open, then
  `catch_up()`: what a long-lived writer such as the annotation server pays. (Since group
  commit the append folds the views in its own transaction and the catch-up finds nothing
  to do.) **annotate apply** is the annotate
  projector's own `apply` within it.

Goal: under 50 ms p95 per edit. Times in ms, p50 / p95 (/ max):

| edit | n | service call | service + read | append + catch-up | annotate apply |
|---|---|---|---|---|---|
{chr(10).join(edit_rows)}

All edits, service + read: p50 {_pct(everything)[0]:.0f} ms, p95 {_pct(everything)[1]:.0f} ms;
append + catch-up: p50 {_pct(applied)[0]:.1f} ms, p95 {_pct(applied)[1]:.1f} ms (slowest kind
at p95: {worst_apply}). Track 2's {edits["track2_rows"]:,} rows were never rewritten (their
last position is still the fit's, {edits["track2_last_position"]}).

Baseline: a non-incremental view would refold everything on each edit;
`store.rebuild("annotate")` over this store ({edits["rebuild_events"]} events,
{edits["boxes_rows"]:,} box rows) takes **{1e3 * edits["rebuild_s"]:,.0f} ms**.

### Heading flips and geometric acceptance against the truth

Each automatic box (the `boxes` view after `fit_video`, source auto) is matched to a true
animal: its detection's mask against the true visible masks of that frame
(`ground_truth/masks.parquet`), the animal it overlaps most. The true box is carried into
that frame's reconstruction (`wildlift.eval.boxes.true_boxes_in_recon`): the rotation by
the similarity's rotation, centre and dims by the frame's depth scale about the camera
(the `synthetic` backend's own emulator, rebuilt with its seed: it is not the flight's
`cut3r/` reconstruction, whose truth is `reconstruction.parquet`).

- **flip**: the box's length axis points against the true front (cosine < 0), before the
  heading proposal (PCA's own signs, the same clusters refitted) and after it (the view).
  **swapped**: the box's length lies nearer the true width than the length
  (|cosine| < cos 45 degrees); such boxes count as flipped or not by a near-zero cosine.
- **IoU**: exact 3D IoU with the true box; acceptance is the share with IoU >= {IOU_GOAL}
  (and >= 0.25). **purity**: median share of the detection's pixels on its animal.
  **range**: median true distance from the camera to the animal.

| scenario | boxes | flips, PCA signs | flips, proposed | swapped | IoU >= 0.5 | IoU >= 0.25 | median IoU | purity | range (m) |
|---|---|---|---|---|---|---|---|---|---|
{chr(10).join(flight_rows)}

Boxes / tracked detections not dropped: {coverage}.

The paper reports 10 % heading flips and 93 % of boxes accepted by an annotator. Those are
human judgements on real footage; these are geometric measures on emulated data, and the
IoU one is much stricter than "acceptable to a person" and than what the method can reach:

- The true box covers the whole body; the cluster sees only the visible surface (the top
  and the side facing the drone), so its box is short of the far side and bottom unless
  the trimmed extents happen to reach them.
- The emulated depth noise grows with the square of the distance (1 % at 50 m, so
  about 1.6 m of standard deviation at the giraffes' 89 m), part of it spatially smooth;
  the masks include background pixels at their boundaries and the depth has flying
  pixels at depth edges. All of it lies along the viewing ray and inflates the box
  there (mostly its width for an animal seen side-on). The fit's depth median removes
  the per-pixel part, not the smooth part: at the giraffes' range the noise is larger
  than the animal's width, so their length axis follows the ray (swapped) and no box
  reaches IoU 0.5. With the emulator's noise switched off the zebra-herd flight reaches
  82 % at IoU >= 0.5 (measured once while choosing the median's window).
- The emulated focal error (std 3 %) squeezes the reconstruction sideways; no
  similarity undoes it, so even a perfect fit to the points is off by that much.
- A merged detection (two animals in one mask, purity well under 1) is scored against
  the animal it overlaps most.
"""
    write_section("annotate", text)
    print(text)


if __name__ == "__main__":
    main(sys.argv[1:] or list(DEFAULT))
