"""Tracking accuracy of WildLIFT-RT on simulated flights, scored by TrackEval; writes its
section of BENCHMARKS.md. Run: .venv/bin/python benchmarks/tracking_bench.py [SCENARIO ...]

Each flight of the suite is simulated at 512x288, ingested with its SRT, reconstructed
and segmented by the emulators, then lifted and tracked twice: with the paper's gates in
reconstruction units (absolute) and with gates in units of the median animal size
(normalised). TrackEval compares the tracked mask boxes with the true visible boxes.
"""

from __future__ import annotations

import datetime as dt
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from store_bench import cpu_model, write_section  # noqa: E402

from wildlift import service as store_service  # noqa: E402
from wildlift.eval.tracking import evaluate, predicted_rows, truth_rows  # noqa: E402
from wildlift.rt import service  # noqa: E402
from wildlift.rt.backends import reconstruction_backend, segmentation_backend  # noqa: E402
from wildlift.rt.track import TrackerConfig  # noqa: E402
from wildlift.sim import PRESETS, SUITE, SimOptions, simulate  # noqa: E402

DEFAULT = ("giraffe-trees", "zebra-crossing", "zebra-herd", "elephant-group", "mixed")
MODES = ("absolute", "normalised")


def run(scenario: str, seed: int, frames: int, work: Path) -> dict:
    flight = work / f"{scenario}-{seed}"
    timings = {}
    start = time.perf_counter()
    # The harsh preset, under which BENCHMARKS.md's tracking figures were measured.
    simulate(flight, scenario, seed, frames=frames,
             options=SimOptions(reconstruction=PRESETS["harsh"]))
    timings["simulate"] = time.perf_counter() - start
    store = work / f"store-{scenario}-{seed}"
    store_service.init_store(store)
    species = sorted({r["species"] for r in _animals(flight)})
    start = time.perf_counter()
    service.ingest(store, flight / "video.mp4", telemetry=flight / "video.SRT",
                   prompt=species, video_id="v")
    timings["ingest"] = time.perf_counter() - start
    start = time.perf_counter()
    service.reconstruct(store, "v", reconstruction_backend("synthetic", input_dir=flight))
    timings["reconstruct"] = time.perf_counter() - start
    start = time.perf_counter()
    service.segment(store, "v", segmentation_backend("synthetic", input_dir=flight))
    timings["segment"] = time.perf_counter() - start
    truth = truth_rows(flight)
    scores = {}
    for mode in MODES:
        start = time.perf_counter()
        config = TrackerConfig.paper(scale_mode=mode)
        service.track_video(store, "v", tracker_config=config)
        timings[f"track ({mode})"] = time.perf_counter() - start
        key = f"{scenario}-{seed}"
        scores[mode] = evaluate({key: truth}, {key: predicted_rows(store, "v")},
                                {key: frames})[key]
    shutil.rmtree(flight, ignore_errors=True)
    shutil.rmtree(store, ignore_errors=True)
    return {"scores": scores, "timings": timings}


def _animals(flight: Path) -> list[dict]:
    import json

    return json.loads((flight / "scene.json").read_text())["animals"]


def main(names: list[str]) -> None:
    began = time.perf_counter()
    entries = [e for e in SUITE if e.scenario in names and e.seed == 0]
    work = Path(tempfile.mkdtemp(prefix="wildlift-tracking-bench-"))
    results = {}
    try:
        for e in entries:
            results[e.scenario] = run(e.scenario, e.seed, e.frames, work)
            print(e.scenario, results[e.scenario]["scores"], flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    rows = []
    for name, r in results.items():
        for mode in MODES:
            s = r["scores"][mode]
            rows.append(f"| {name} | {mode} | {s['IDF1']:.3f} | {s['MOTA']:.3f} | "
                        f"{s['HOTA']:.3f} | {s['IDSW']:.0f} | {s['Recall']:.3f} | "
                        f"{s['IDs']:.0f} / {s['GT_IDs']:.0f} |")
    stage_rows = []
    for name, r in results.items():
        t = r["timings"]
        stage_rows.append(f"| {name} | " + " | ".join(f"{t[k]:.1f}" for k in (
            "simulate", "ingest", "reconstruct", "segment", "track (absolute)",
            "track (normalised)")) + " |")
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    text = f"""## Tracking accuracy on the simulator (TrackEval)

Run with `.venv/bin/python benchmarks/tracking_bench.py` (about {(time.perf_counter() - began) / 60:.0f} minutes); it
rewrites this section. Machine: {cpu_model()}. Date: {when}.

Suite entries with seed 0 at 512x288, the emulators' default settings (reconstruction
scale drawn in 0.2-5 per flight, so the paper's delta_max = 8 reconstruction units means
something different in each), the paper's tracker. Scores are TrackEval's (CLEAR,
Identity, HOTA) on the tracked mask boxes against the true visible boxes; a detection the
segmentation emulator merged or missed counts against the tracker as it would on real
footage.

| scenario | gates | IDF1 | MOTA | HOTA | IDSW | recall | predicted / true ids |
|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

Stage wall times (s):

| scenario | simulate | ingest | reconstruct | segment | track (absolute) | track (normalised) |
|---|---|---|---|---|---|---|
{chr(10).join(stage_rows)}
"""
    write_section("tracking", text)
    print(text)


if __name__ == "__main__":
    main(sys.argv[1:] or list(DEFAULT))
