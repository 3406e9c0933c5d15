"""WildLIFT-RT stage 1 benchmarks; writes its section of BENCHMARKS.md. Run: .venv/bin/python benchmarks/rt_bench.py

Lifting is timed on two 1280x720 frames of the suite's `mixed` scene (seven animals in
view) with the emulated CUT3R reconstruction at 512x288 and the true masks as COCO RLE,
side by side with two per-mask, whole-image baselines (one picks exactly `lift`'s pixels,
one cv2's nearest-neighbour ones); the tracker on synthetic observations of seven animals
over 500 frames.
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np
import scipy

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# One writer for BENCHMARKS.md's sections, so the benches keep each other's.
from store_bench import cpu_model, write_section  # noqa: E402

from wildlift.io import rle  # noqa: E402
from wildlift.rt.lift import Cluster, LiftConfig, _cluster, lift  # noqa: E402
from wildlift.rt.stitch import StitchConfig, Tracklet, stitch  # noqa: E402
from wildlift.rt.track import Observation, Tracker, TrackerConfig  # noqa: E402
from wildlift.rt.types import Reconstruction  # noqa: E402
from wildlift.sim import SUITE, build_scene  # noqa: E402
from wildlift.sim.emulate import PRESETS, ReconstructionEmulator  # noqa: E402
from wildlift.sim.render import ANIMAL_BASE, render  # noqa: E402

SCENARIO = "mixed"
ENTRY = next(e for e in SUITE if e.scenario == SCENARIO)
VIDEO = (1280, 720)
LIFT_FRAMES = [0, 50]  # all seven animals in view
LIFT_REPEATS = 200
TRACK_FRAMES, TRACK_ANIMALS = 500, 7
CONFIG = LiftConfig()

Lifter = Callable[[Reconstruction, Sequence[dict]], list[Cluster]]


def lift_per_mask_resize(recon: Reconstruction, masks: Sequence[dict]) -> list[Cluster]:
    """Baseline: each mask decoded, resized to the model with cv2 nearest, cropped and used
    to index the whole pointmap."""
    layout = recon.layout
    (w, h), (x0, y0) = layout.model, layout.crop
    points_world = recon.points_world()
    usable = recon.conf >= CONFIG.min_confidence
    out = []
    for k, mask in enumerate(masks):
        resized = cv2.resize(rle.decode(mask).view(np.uint8), layout.resized,
                             interpolation=cv2.INTER_NEAREST)
        under = resized[y0:y0 + h, x0:x0 + w].view(bool) & usable
        out.append(_cluster(k, points_world[under], CONFIG))
    return out


def lift_per_mask_gather(recon: Reconstruction, masks: Sequence[dict]) -> list[Cluster]:
    """Baseline: each mask sampled at every model pixel through `source_pixels` (the exact
    correspondence `lift` uses, one full-image pass per mask)."""
    layout = recon.layout
    w, h = layout.model
    source = layout.source_pixels()
    points_world = recon.points_world()
    usable = recon.conf >= CONFIG.min_confidence
    out = []
    for k, mask in enumerate(masks):
        under = rle.decode(mask).ravel()[source].reshape(h, w) & usable
        out.append(_cluster(k, points_world[under], CONFIG))
    return out


def lifting_inputs() -> list[tuple[Reconstruction, list[dict]]]:
    """Per frame: the emulated reconstruction and the seven true masks (RLE, video size)."""
    scene = build_scene(ENTRY.scenario, ENTRY.seed, frames=ENTRY.frames, size=VIDEO)
    flight = scene.flight
    # The harsh preset's depth, as when BENCHMARKS.md's lifting times were measured.
    emulator = ReconstructionEmulator(PRESETS["harsh"], np.random.default_rng(0),
                                      cam2world=flight.cam2world, K=flight.K,
                                      width=flight.width, height=flight.height)
    out = []
    for f in LIFT_FRAMES:
        posed = [a.parts_world(f) for a in scene.animals]
        frame = render(cam2world=flight.cam2world[f], K=flight.K[f], width=flight.width,
                       height=flight.height, terrain=scene.terrain, vegetation=scene.vegetation,
                       animals=list(scene.animals), posed=posed, frame=f, look=scene.look)
        view, _ = emulator.frame(f, frame.depth)
        recon = Reconstruction(f, view.depth, view.conf, view.cam2world, view.K, emulator.layout)
        ids = [ANIMAL_BASE + a.track_id for a in scene.animals]
        masks = list(rle.encode_labels(frame.labels, ids).values())
        out.append((recon, masks))
    return out


def time_lifting(inputs, lifters: dict[str, Lifter]) -> dict[str, list[float]]:
    """Seconds per frame of each lifter, interleaved call by call so all see the same
    machine; `lift` and the exact baseline are checked to agree first."""
    for recon, masks in inputs:
        for ours, baseline in zip(lift(recon, masks), lift_per_mask_gather(recon, masks),
                                  strict=True):
            if not np.array_equal(ours.points_world, baseline.points_world):
                raise AssertionError(f"mask {ours.det_index}: the baseline's points differ")
    times: dict[str, list[float]] = {name: [] for name in lifters}
    for _ in range(LIFT_REPEATS):
        for recon, masks in inputs:
            for name, fn in lifters.items():
                start = time.perf_counter()
                fn(recon, masks)
                times[name].append(time.perf_counter() - start)
    return times


def pointmap_time(inputs) -> tuple[float, float]:
    """Median and best seconds of `Reconstruction.points_world` alone, which every lifter
    pays once per frame."""
    times = []
    for _ in range(LIFT_REPEATS // 4):
        for recon, _ in inputs:
            start = time.perf_counter()
            recon.points_world()
            times.append(time.perf_counter() - start)
    return statistics.median(times), min(times)


HERD_EYE = np.array([0.0, 0.0, 40.0])  # the drone, above the herd


def herd_observations() -> list[list[Observation]]:
    """Seven animals wandering in a 60-unit square (sizes ~1.5, speed ~0.2 unit/frame),
    each missed on 5% of frames and hidden for 30 frames once; masks are RLE boxes at
    1280x720 that follow the centroids."""
    rng = np.random.default_rng(0)
    position = rng.uniform(-30, 30, (TRACK_ANIMALS, 3)) * [1, 1, 0.1]
    velocity = rng.normal(0, 0.15, (TRACK_ANIMALS, 3)) * [1, 1, 0.1]
    hide_from = rng.integers(50, TRACK_FRAMES - 50, TRACK_ANIMALS)
    frames = []
    for f in range(TRACK_FRAMES):
        velocity += rng.normal(0, 0.01, velocity.shape)
        position += velocity
        obs = []
        for k in rng.permutation(TRACK_ANIMALS):
            if hide_from[k] <= f < hide_from[k] + 30 or rng.random() < 0.05:
                continue
            u, v = (np.clip(640 + 18 * position[k, :2], 0, 1200)).astype(int)
            mask = np.zeros((720, 1280), bool)
            mask[v // 2: v // 2 + 60, u: u + 80] = True
            obs.append(Observation(f, len(obs), "zebra", position[k] + rng.normal(0, 0.1, 3),
                                   rle.encode(mask), 1.5, score=0.9, eye=HERD_EYE))
        frames.append(obs)
    return frames


def time_tracking(frames: list[list[Observation]], config: TrackerConfig
                  ) -> tuple[float, float, int, list]:
    """Median seconds per frame and total seconds over the sequence (best of 3), the
    number of identities the tracker made, and its assignments."""
    best, per_frame, n_tracks, assigned = np.inf, [], 0, []
    for _ in range(3):
        tracker, times, out = Tracker(config), [], []
        start = time.perf_counter()
        for observations in frames:
            t0 = time.perf_counter()
            out += tracker.step(observations)
            times.append(time.perf_counter() - t0)
        total = time.perf_counter() - start
        if total < best:
            best, per_frame, assigned = total, times, out
            n_tracks = len({a.track_id for a in out})
    return statistics.median(per_frame), best, n_tracks, assigned


def time_stitching(frames: list[list[Observation]], assigned: list,
                   config: StitchConfig | None = None) -> tuple[float, int]:
    """Best of 3 seconds of `stitch` over the tracker's tracks (each track's size the
    observations' 1.5), and the identities after it."""
    by_key = {(o.frame, o.det_index): o for f in frames for o in f}
    rows: dict[int, list[Observation]] = {}
    for a in assigned:
        rows.setdefault(a.track_id, []).append(by_key[(a.frame, a.det_index)])
    tracklets = [Tracklet(t, "zebra", np.array([o.frame for o in obs]),
                          np.array([o.centroid for o in obs]), np.tile(HERD_EYE, (len(obs), 1)),
                          1.5) for t, obs in rows.items()]
    best, links = np.inf, []
    for _ in range(3):
        start = time.perf_counter()
        links = stitch(tracklets, 30.0, config or StitchConfig())
        best = min(best, time.perf_counter() - start)
    return best, len(tracklets) - len(links)


def machine() -> str:
    return (f"{cpu_model()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; "
            f"Python {platform.python_version()}, numpy {np.__version__}, scipy "
            f"{scipy.__version__}, OpenCV {cv2.__version__}")


def main() -> None:
    began, load = time.perf_counter(), os.getloadavg()[0]
    inputs = lifting_inputs()
    n_masks = sum(len(m) for _, m in inputs) / len(inputs)
    lifters: dict[str, Lifter] = {"lift": lift, "gather": lift_per_mask_gather,
                                  "resize": lift_per_mask_resize}
    runs = time_lifting(inputs, lifters)
    times = {name: statistics.median(t) for name, t in runs.items()}
    best = {name: min(t) for name, t in runs.items()}
    pointmap, pointmap_best = pointmap_time(inputs)
    recon = inputs[0][0]
    w, h = recon.layout.model
    pointmap_bytes = h * w * 3 * 8  # the float64 pointmap every lifter reads
    points = np.mean([sum(c.n_raw for c in lift(r, m)) for r, m in inputs])
    ours = times["lift"]

    frames = herd_observations()
    n_obs = sum(len(f) for f in frames)
    track_median, track_total, n_tracks, assigned = time_tracking(frames, TrackerConfig())
    stitch_total, n_stitched = time_stitching(frames, assigned)
    _, n_paced = time_stitching(frames, assigned, StitchConfig(speed=5.0))
    paper_median, paper_total, paper_tracks, _ = time_tracking(frames, TrackerConfig.paper())

    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")

    def row(name: str, label: str) -> str:
        t, b = times[name], best[name]
        return (f"| {label} | {t * 1e3:.2f} ms ({b * 1e3:.2f}) | "
                f"{(t - pointmap) / n_masks * 1e3:.3f} ms ({(b - pointmap_best) / n_masks * 1e3:.3f}) | "
                f"{t / ours:.2f}x ({b / best['lift']:.2f}x) |")

    text = f"""## WildLIFT-RT stage 1: lifting and tracking

Run with `.venv/bin/python benchmarks/rt_bench.py` (about {time.perf_counter() - began:.0f} s); it rewrites
this section. Machine: {machine()}; 1-minute load average {load:.1f} at the start. Date: {when}.

**Lifting.** Frames {LIFT_FRAMES} of the suite's `{SCENARIO}` scene rendered at
{VIDEO[0]}x{VIDEO[1]}, the emulated CUT3R reconstruction at {w}x{h} (default noise,
flying pixels included) and the {n_masks:.0f} true masks per frame as COCO RLE, as the
segmentation backend hands them over. Each call reads the masks, computes the pointmap
once, selects the points under every mask and runs the IQR filter. `lift` reads each RLE
over the columns it spans and samples it on the model pixels under its box; two baselines
decode every mask whole and work over the whole model image: `gather` samples it at every model pixel
through `source_pixels` (the same pixels as `lift`; checked), `resize` resizes it with
cv2 nearest and crops (cv2 rounds pixel centres its own way: a few per cent of the edge
pixels differ). {LIFT_REPEATS} interleaved calls per frame and lifter; medians, and in
brackets the best call, the least disturbed by other work on the machine.

| lifter | per frame | per mask, pointmap excluded | time vs `lift` |
|---|---|---|---|
{row("lift", "`lift` (mask's box only)")}
{row("gather", "per-mask full-image gather")}
{row("resize", "per-mask cv2.resize nearest")}

The pointmap (`Reconstruction.points_world`, {pointmap_bytes / 2**20:.1f} MiB of float64)
takes {pointmap * 1e3:.2f} ms ({pointmap_best * 1e3:.2f}) of each frame, {pointmap / ours:.0%} of `lift`'s
time. `lift` consumes pointmaps at {pointmap_bytes / ours / 2**30:.2f} GiB/s ({pointmap_bytes / best["lift"] / 2**30:.2f}), {1 / ours:.0f}
frames/s ({1 / best["lift"]:.0f}); {points:.0f} points lie under the {n_masks:.0f} masks of a frame
({points / (h * w):.1%} of the pixels).

**Tracking.** {TRACK_ANIMALS} animals over {TRACK_FRAMES} frames ({n_obs} observations;
each missed on 5% of frames and hidden for 30 frames once, so some return from the dormant
pool), RLE masks at 1280x720, the drone above them, sampled at 30 frames/s. With the
defaults the tracker takes a median {track_median * 1e3:.2f} ms per frame, the whole
sequence {track_total:.2f} s, and makes {n_tracks} tracks; the stitching pass over them
takes {stitch_total * 1e3:.1f} ms and leaves {n_stitched} identities for the {TRACK_ANIMALS}
animals: **{TRACK_FRAMES / (track_total + stitch_total):.0f} frames/s with stitching** (best of 3
each). These animals move about 4 body lengths per second, beyond the default walk of
one the stitching allows a hidden animal; at their pace (`wildlift stitch --speed 5`) it
leaves {n_paced} identities. The paper's tracker in the same run: {paper_median * 1e3:.2f} ms per frame,
{TRACK_FRAMES / paper_total:.0f} frames/s, {paper_tracks} identities.
"""
    write_section("rt", text)
    print(text)


if __name__ == "__main__":
    main()
