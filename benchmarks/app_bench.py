"""The box tool's server side: frame switches with 100,000 points, and one edit through the
held store against the same edit opening the store per call; writes its section of
BENCHMARKS.md. Run: .venv/bin/python benchmarks/app_bench.py

A zebra-herd flight (seed 0, 512x288, 40 frames: the model image holds about 147,000
pixels, so the cloud is cut to 100,000 points) through the pipeline
(`annotate_bench.pipeline`), then an `AnnotationApp` on a local viser server with a test
session (the same code a browser client runs, without the websocket). The two edit paths
run interleaved, edit by edit.
"""

from __future__ import annotations

import datetime as dt
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import viser

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotate_bench import pipeline  # noqa: E402
from store_bench import cpu_model, write_section  # noqa: E402

from wildlift.annotate import service as annotate  # noqa: E402
from wildlift.annotate.app import AnnotationApp  # noqa: E402
from wildlift.service import open_for_reading  # noqa: E402
from wildlift.session import Session  # noqa: E402

POINTS = 100_000
EDITS = 40
CACHED = 16  # frames revisited; the app keeps 32 in its cache


def _pct(values: list[float]) -> str:
    a = 1e3 * np.asarray(values)
    return f"{np.median(a):.1f} / {np.percentile(a, 95):.1f}"


def main() -> None:
    began = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="wildlift-app-bench-"))
    try:
        _, store, _ = pipeline("zebra-herd", 0, 40, work)
        with open_for_reading(store) as opened:
            boxes = opened.query("SELECT track_id, frame, cx, cy, cz FROM boxes ORDER BY "
                                 "track_id, frame").to_pylist()
        cold, warm, held_ms, open_ms = [], [], [], []
        with Session.hold(store) as held:
            server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
            app = AnnotationApp(held, "v", server, max_points=POINTS, poll_s=None)
            try:
                session = app.session_for_tests()
                n_points = len(session.nodes["points"].points)
                for f in app.frames[1:] + app.frames[:1]:
                    session.set_frame(f)
                    cold.append(session.last_switch_s)
                recent = (app.frames[1:] + app.frames[:1])[-CACHED:]  # still in the LRU
                for _ in range(2):
                    for f in recent:
                        session.set_frame(f)
                        warm.append(session.last_switch_s)
                for box in boxes[:EDITS]:
                    center = [box["cx"], box["cy"], box["cz"] + 0.01]
                    start = time.perf_counter()
                    annotate.set_box(held, "v", box["track_id"], box["frame"], center=center)
                    held_ms.append(time.perf_counter() - start)
            finally:
                app.close()
                server.stop()
        # The baseline: the same edits, each call opening and closing the store (the CLI).
        for box in boxes[:EDITS]:
            center = [box["cx"], box["cy"], box["cz"] + 0.02]
            start = time.perf_counter()
            annotate.set_box(store, "v", box["track_id"], box["frame"], center=center)
            open_ms.append(time.perf_counter() - start)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    ratio = np.median(open_ms) / np.median(held_ms)
    text = f"""## The box tool (server side)

Run with `.venv/bin/python benchmarks/app_bench.py` (about
{(time.perf_counter() - began) / 60:.1f} minutes); it rewrites this section. Machine:
{cpu_model()}, {os.cpu_count()} cores. Date: {when}.

zebra-herd (seed 0, 512x288, 40 frames) through the pipeline; an `AnnotationApp` with
`max_points={POINTS:,}` ({n_points:,} points sent per frame) on a local viser server, one
session. Times in ms, median / p95.

| measure | ms | n |
|---|---|---|
| frame switch, first visit (depth artifact, unprojection, video decode, scene update) | **{_pct(cold)}** | {len(cold)} |
| frame switch, back to one of the last {CACHED} frames (cached: scene update only) | **{_pct(warm)}** | {len(warm)} |
| set-box through the held store (what a browser edit costs) | **{_pct(held_ms)}** | {len(held_ms)} |
| set-box opening and closing the store per call (the CLI; baseline) | {_pct(open_ms)} | {len(open_ms)} |

Goal: frame switches under 150 ms server-side with 100,000 points. Holding the store makes
an edit {ratio:.0f}x cheaper than opening it per call: the open, the catch-up and the
`views/` snapshot written at close are what the CLI pays. The browser's own rendering
(software WebGL on this machine) comes on top and is not measured here.
"""
    write_section("app", text)
    print(text)


if __name__ == "__main__":
    main()
