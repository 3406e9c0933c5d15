"""End to end: `wildlift demo` on the default scene, its steps and the pipeline's stages;
writes its section of BENCHMARKS.md. Run: .venv/bin/python benchmarks/pipeline_bench.py

The default scene is the suite's `mixed` entry (seed 0, 512x288, 200 frames, seven
animals of four species). Reconstruction and segmentation are the emulators here (the
stand-ins for CUT3R and Grounded-SAM-2, which run where the GPU is); the other stages are
WildLIFT's own and must keep up with the video: faster than 10 frames per second.
"""

from __future__ import annotations

import datetime as dt
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from store_bench import cpu_model, write_section  # noqa: E402

from exporters.demo import demo  # noqa: E402

MODEL_STAGES = ("reconstruct", "segment")


def main() -> None:
    work = Path(tempfile.mkdtemp(prefix="wildlift-pipeline-bench-"))
    start = time.perf_counter()
    try:
        result = demo(work / "demo")
        wall = time.perf_counter() - start
    finally:
        shutil.rmtree(work, ignore_errors=True)
    frames = 200
    stages = result.run.stages
    own = [s for s in stages if s.stage not in MODEL_STAGES]
    own_s = sum(s.seconds for s in own)
    steps = "\n".join(f"| {name} | {seconds:.1f} |" for name, seconds in result.seconds.items())
    stage_rows = "\n".join(
        f"| {s.stage} | {s.seconds:.1f} | {frames / s.seconds:,.0f} | {s.detail} |"
        for s in stages)
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    text = f"""## End to end: `wildlift demo`

Run with `.venv/bin/python benchmarks/pipeline_bench.py` (about
{wall / 60:.1f} minutes); it rewrites this section. Machine: {cpu_model()},
{os.cpu_count()} cores. Date: {when}.

`wildlift demo` on the default scene (`mixed`: 512x288, 200 frames, 7 animals):
**{wall:.0f} s wall** (goal: under 2 minutes).

| step | seconds |
|---|---|
{steps}

The pipeline's stages (reconstruct and segment are the emulators standing in for the
models):

| stage | seconds | frames per second | |
|---|---|---|---|
{stage_rows}

WildLIFT's own stages ({", ".join(s.stage for s in own)}) together: {own_s:.1f} s,
**{frames / own_s:.1f} frames per second** (goal: faster than 10 FPS video, so that
WildLIFT is never the bottleneck next to the models).
"""
    write_section("pipeline", text)
    print(text)


if __name__ == "__main__":
    main()
