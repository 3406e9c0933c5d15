"""Simulator benchmarks; writes its section of BENCHMARKS.md. Run: .venv/bin/python benchmarks/sim_bench.py

Render speed is timed around `render()` alone (the animals are posed before the clock
starts); the suite scene is then written in full by `simulate`, as `wildlift sim` does.
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# One writer for BENCHMARKS.md's sections, so the store bench and this one keep each other's.
from store_bench import cpu_model, write_section  # noqa: E402

from wildlift.sim import SCENARIOS, SUITE, build_scene, simulate  # noqa: E402
from wildlift.sim.render import _ground_hits_full, ground_hits, render  # noqa: E402

SCENARIO = "mixed"
ENTRY = next(e for e in SUITE if e.scenario == SCENARIO)
SMALL, LARGE = (512, 288), (1280, 720)
RENDER_GOAL_S = 20.0


def render_times(size: tuple[int, int], frames: list[int]) -> tuple[list[float], list[float]]:
    """Wall and process-CPU seconds per `render()` call for ``frames`` of the suite's flight."""
    scene = build_scene(ENTRY.scenario, ENTRY.seed, frames=ENTRY.frames, size=size)
    flight = scene.flight
    noise = np.random.default_rng(0)
    wall, cpu = [], []
    for f in frames:
        posed = [a.parts_world(f) for a in scene.animals]
        start, start_cpu = time.perf_counter(), time.process_time()
        render(cam2world=flight.cam2world[f], K=flight.K[f], width=size[0], height=size[1],
               terrain=scene.terrain, vegetation=scene.vegetation, animals=list(scene.animals),
               posed=posed, frame=f, look=scene.look, noise_rng=noise)
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return wall, cpu


def ground_times(size: tuple[int, int], frames: list[int]) -> tuple[float, float]:
    """Median seconds of the ground solve per frame: coarse-to-fine (what `render` does)
    against every ray solved on its own (the baseline), on the same rays."""
    scene = build_scene(ENTRY.scenario, ENTRY.seed, frames=ENTRY.frames, size=size)
    flight = scene.flight
    width, height = size
    fast, full = [], []
    for f in frames:
        K, pose = flight.K[f], flight.cam2world[f]
        u, v = np.meshgrid(np.arange(width), np.arange(height))
        rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], -1)
        dirs = rays.reshape(-1, 3) @ pose[:3, :3].T
        start = time.perf_counter()
        ground_hits(scene.terrain, pose[:3, 3], dirs, (height, width))
        fast.append(time.perf_counter() - start)
        start = time.perf_counter()
        _ground_hits_full(scene.terrain, pose[:3, 3], dirs)
        full.append(time.perf_counter() - start)
    return statistics.median(fast), statistics.median(full)


def size_of(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def machine() -> str:
    return (f"{cpu_model()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; "
            f"Python {platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__}")


def main() -> None:
    began, load = time.perf_counter(), os.getloadavg()[0]
    # Every frame at the suite size; an even spread of the same flight at 720p, where
    # one frame costs about six times as much.
    small, small_cpu = render_times(SMALL, list(range(ENTRY.frames)))
    large, _ = render_times(LARGE, np.linspace(0, ENTRY.frames - 1, 30).astype(int).tolist())
    ground_fast, ground_full = ground_times(SMALL, list(range(0, ENTRY.frames, 10)))
    work = Path(tempfile.mkdtemp(prefix="wildlift-sim-bench-"))
    out = work / "flight"
    try:
        start = time.perf_counter()
        summary = simulate(out, ENTRY.scenario, ENTRY.seed, frames=ENTRY.frames, size=SMALL)
        wall = time.perf_counter() - start
        written = {entry.name: size_of(entry) for entry in sorted(out.iterdir())}
        dense = size_of(out / "ground_truth" / "depth") + size_of(out / "ground_truth" / "instances")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    total = sum(written.values())
    render_total = sum(small)
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    breakdown = ", ".join(f"{name} {n / 2**20:.1f}" for name, n in written.items())
    text = f"""## Simulator

Run with `.venv/bin/python benchmarks/sim_bench.py` (about {(time.perf_counter() - began) / 60:.0f} minutes); it rewrites
this section. Machine: {machine()}; 1-minute load average {load:.1f} at the start. Date: {when}.

The scene is the suite's `{SCENARIO}` entry, seed {ENTRY.seed}, {ENTRY.frames} frames:
{SCENARIOS[SCENARIO].description} ({summary.animals} animals). Render speed is `render()`
alone, one frame per call; figures are medians over frames. Its process CPU time is
{sum(small_cpu) / render_total:.1f}x its wall time, so other work on the machine slows it at once.
The ground solve, the largest stage, is also timed side by side with its baseline (every
ray solved on its own) on the same rays.

| measure | result |
|---|---|
| render, 512x288, all {len(small)} frames | {1 / statistics.median(small):.1f} frames/s (median {statistics.median(small) * 1000:.0f} ms, max {max(small) * 1000:.0f} ms) |
| render, 1280x720, {len(large)} frames spread over the flight | {1 / statistics.median(large):.2f} frames/s (median {statistics.median(large) * 1000:.0f} ms, max {max(large) * 1000:.0f} ms) |
| ground solve per 512x288 frame: coarse-to-fine vs per-ray baseline | {ground_fast * 1000:.0f} ms vs {ground_full * 1000:.0f} ms ({ground_full / ground_fast:.1f}x faster) |
| render-only total, {len(small)} frames at 512x288 (goal < {RENDER_GOAL_S:.0f} s) | **{render_total:.1f} s** wall ({"met" if render_total < RENDER_GOAL_S else "missed"}), {sum(small_cpu):.1f} s CPU |
| `simulate`, the whole scene at 512x288 (video, SRT, ground truth, CUT3R and Grounded-SAM-2 emulation) | {wall:.1f} s ({summary.frames / wall:.1f} frames/s) |
| bytes written | {total / 2**20:.1f} MiB ({total:,} bytes) |

By entry (MiB): {breakdown}. Of that, {dense / 2**20:.1f} MiB
are the per-frame ground-truth depth and instance maps that `--no-dense` leaves out.
"""
    write_section("sim", text)
    print(text)


if __name__ == "__main__":
    main()
