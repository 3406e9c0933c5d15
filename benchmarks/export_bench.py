"""Exporter benchmarks: time and size of each format for about 100,000 boxes; writes its
section of BENCHMARKS.md. Run: .venv/bin/python benchmarks/export_bench.py

The boxes: the suite's `mixed` flight (seed 0, 512x288, 200 frames, 7 animals) through the
whole pipeline (`annotate_bench.pipeline`) and a viewpoint run gives about 1,070 real boxes
with cameras, masks and occlusion. For the box-level formats (KITTI, Omni3D, CSV, MOT) that
export is tiled in memory to ~100,000 boxes: 10 copies of the video (each its own video id,
so 2,000 frames and images) with the herd repeated 10 times per frame (each copy of an
animal its own track, moved sideways by a few body lengths). The catalog reads a store, so
it gets its own: 10 tracks of 10,000 frames of fitted boxes (100,000 rows in `boxes` and
`face_labels`). The Rerun replay reads a store with images and point clouds: it is
measured on the real flight alone and reported per box.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotate_bench import pipeline  # noqa: E402
from store_bench import cpu_model, write_section  # noqa: E402

from exporters.catalog import export_catalog  # noqa: E402
from exporters.kitti import export_kitti  # noqa: E402
from exporters.omni3d import export_omni3d  # noqa: E402
from exporters.replay import replay  # noqa: E402
from exporters.source import ExportSet, load_export  # noqa: E402
from exporters.tables import export_csv, export_mot  # noqa: E402
from wildlift import service as store_service  # noqa: E402
from wildlift.events import BoxesFitted, FittingRan, video_stream  # noqa: E402
from wildlift.geometry import OrientedBoxes, axis_angle_to_matrix, matrix_to_quat  # noqa: E402
from wildlift.viewpoint.service import compute_viewpoints  # noqa: E402

VIDEO_COPIES, HERD_COPIES = 10, 10
CATALOG_TRACKS, CATALOG_FRAMES = 10, 10_000


def tiled(data: ExportSet, copies: int, herd: int) -> ExportSet:
    """``copies`` of every video, each frame's herd repeated ``herd`` times side by side."""
    videos = []
    for v in data.videos:
        n = len(v.frames)
        k = np.repeat(np.arange(herd), n)
        rows = np.tile(np.arange(n), herd)
        step = 3.0 * float(np.median(v.boxes.dims[:, 0]))  # a few body lengths
        center = v.boxes.center[rows] + (k * step)[:, None] * np.array([1.0, 0.0, 0.0])
        order = np.lexsort((v.track_ids[rows] + 1000 * k, v.frames[rows]))
        boxes = OrientedBoxes(center[order], v.boxes.dims[rows][order],
                              v.boxes.quat_wxyz[rows][order])

        def pick(values, _rows=rows, _order=order):
            return [values[i] for i in _rows[_order]]

        for c in range(copies):
            videos.append(dataclasses.replace(
                v, video_id=f"{v.video_id}-{c}", frames=v.frames[rows][order],
                track_ids=(v.track_ids[rows] + 1000 * k)[order], classes=pick(v.classes),
                boxes=boxes, sources=pick(v.sources), reviewed=pick(v.reviewed),
                rles=pick(v.rles), bbox2d=v.bbox2d[rows][order],
                scores=v.scores[rows][order], occlusion_pct=v.occlusion_pct[rows][order]))
    return ExportSet(videos, data.position)


def catalog_store(path: Path) -> int:
    store_service.init_store(path)
    n = 0
    with store_service.open_store(path) as opened:
        for track in range(1, CATALOG_TRACKS + 1):
            boxes = []
            for f in range(CATALOG_FRAMES):
                R = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), 0.001 * f)
                boxes.append({"frame": f, "center": [0.05 * f, 3.0 * track, 1.0],
                              "dims": [2.5, 0.7, 1.4], "quat": matrix_to_quat(R).tolist(),
                              "heading_confidence": 0.9, "n_points": 300})
            n += len(boxes)
            event = BoxesFitted(video_id="v", run_id="fit-bench", track_run_id="track-bench",
                                track_id=track, up="gimbal", boxes=boxes)
            opened.append(video_stream("v"), [event.to_new_event(actor="pipeline:fit@0")])
        ran = FittingRan(video_id="v", run_id="fit-bench", track_run_id="track-bench",
                         settings={}, n_tracks=CATALOG_TRACKS, n_boxes=n)
        opened.append(video_stream("v"), [ran.to_new_event(actor="pipeline:fit@0")])
    return n


def timed(fn, *args, **kwargs):
    start = time.perf_counter()
    result = fn(*args, **kwargs)
    return result, time.perf_counter() - start


def main() -> None:
    began = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="wildlift-export-bench-"))
    rows = []
    try:
        flight, store, _ = pipeline("mixed", 0, 200, work)
        compute_viewpoints(store, "v")
        real = load_export(store)
        data = tiled(real, VIDEO_COPIES, HERD_COPIES)
        print("boxes", real.n_boxes, "->", data.n_boxes, flush=True)
        for name, fn, kwargs in (
                ("kitti", export_kitti, {"store_path": store}),
                ("omni3d", export_omni3d, {}),
                ("csv", export_csv, {}),
                ("mot", export_mot, {})):
            result, seconds = timed(fn, data, work / name, **kwargs)
            images = sum(f.stat().st_size for f in result.files
                         if f.suffix in (".png", ".jpg"))
            rows.append((name, data.n_boxes, seconds, result.n_bytes, len(result.files),
                         images))
            print(rows[-1], flush=True)
            shutil.rmtree(work / name)
        cat_store = work / "catalog-store"
        n_catalog = catalog_store(cat_store)
        result, seconds = timed(export_catalog, cat_store, work / "catalog")
        rows.append(("catalog", n_catalog, seconds, result.n_bytes, len(result.files), 0))
        print(rows[-1], flush=True)
        result, seconds = timed(replay, store, work / "replay" / "mixed.rrd")
        rows.append(("replay (real flight only)", real.n_boxes, seconds, result.n_bytes,
                     len(result.files), 0))
        print(rows[-1], flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    table = "\n".join(
        f"| {name} | {n:,} | {s:.1f} | {1e6 * s / n:.0f} | {size / 2**20:,.1f} | "
        f"{images / size:.0%} | {(size - images) / n:,.0f} | {files:,} |"
        for name, n, s, size, files, images in rows)
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    text = f"""## Exporters: time and size

Run with `.venv/bin/python benchmarks/export_bench.py` (about
{(time.perf_counter() - began) / 60:.0f} minutes); it rewrites this section. Machine:
{cpu_model()}, {os.cpu_count()} cores. Date: {when}.

The boxes: the suite's `mixed` flight (512x288, 200 frames) through the pipeline and a
viewpoint run ({real.n_boxes:,} boxes), tiled in memory to {data.n_boxes:,} boxes for the
box formats: {VIDEO_COPIES} copies of the video (2,000 frames, so 2,000 images) with the
herd repeated {HERD_COPIES} times per frame. The catalog exports a store of
{CATALOG_TRACKS} tracks x {CATALOG_FRAMES:,} frames of fitted boxes. The replay (images,
masks, point clouds of up to 20,000 points a frame, boxes, history) is measured on the
real flight only. KITTI writes the frames as PNG, Omni3D as JPEG (quality 95), both at
512x288: the "images" column is their share of the bytes; "bytes per box" leaves them out.

| format | boxes | seconds | µs per box | MiB | images | bytes per box (no images) | files |
|---|---|---|---|---|---|---|---|
{table}
"""
    write_section("export", text)
    print(text)


if __name__ == "__main__":
    main()
