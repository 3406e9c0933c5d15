"""Many annotators at once, this checkout against an earlier commit side by side: eight
clients editing through one held store, one edit on a 10,000-frame track, ``wildlift
--help`` and one CLI edit, process start to exit; writes the section ``concurrency`` of
BENCHMARKS.md.

Run: .venv/bin/python benchmarks/concurrency_bench.py BASE_COMMIT [ROUNDS [SECONDS]]
(about 3 minutes a round with SECONDS = 60)

Each measurement (`concurrency_probe.py`) runs in its own process with PYTHONPATH on one
checkout, with bytecode caches allowed (as an installed package has them) (a git worktree of BASE_COMMIT, or this one), alternating base and this, so both
see the same machine. The stores are made once, by this checkout, and copied for each
measurement: a herd of 8 frames tracked with the paper's tracker (more tracks than
clients) for the load, and the demo's flight (`mixed`, 200 frames) for the CLI edit.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from store_bench import cpu_model, write_section  # noqa: E402

# The installed entry points name `exporters.commands`; a checkout from before it existed
# gets this stand-in, which loads its commands as that checkout's entry points did.
_OLD_PLUGINS = ("from exporters.cli import export, replay  # noqa: F401\n"
                "from exporters.demo import demo_command as demo  # noqa: F401\n")


def _templates(work: Path) -> tuple[Path, Path]:
    from wildlift import service as store_service
    from wildlift.annotate.service import fit_video
    from wildlift.pipeline import run_video
    from wildlift.rt import service
    from wildlift.rt.backends import reconstruction_backend, segmentation_backend
    from wildlift.rt.track import TrackerConfig
    from wildlift.sim import simulate

    herd, load = work / "herd", work / "load-store"
    simulate(herd, "zebra-herd", 0, frames=8, size=(256, 144))
    store_service.init_store(load)
    service.ingest(load, herd / "video.mp4", telemetry=herd / "video.SRT", prompt=["zebra"],
                   video_id="v")
    service.reconstruct(load, "v", reconstruction_backend("synthetic", input_dir=herd))
    service.segment(load, "v", segmentation_backend("synthetic", input_dir=herd))
    service.track_video(load, "v", tracker_config=TrackerConfig.paper())
    fit_video(load, "v")
    flight, demo = work / "flight", work / "demo-store"
    simulate(flight, "mixed", 0)
    species = sorted({a["species"] for a in
                      json.loads((flight / "scene.json").read_text())["animals"]})
    run_video(demo, flight / "video.mp4", prompt=species, telemetry=flight / "video.SRT",
              video_id="v", reconstruct="synthetic", reconstruct_options={"input_dir": flight},
              segment="synthetic", segment_options={"input_dir": flight})
    return load, demo


def _probe(tree: Path, what: str, work: Path, *extra: str) -> dict:
    work.mkdir(parents=True)
    out = work / "out.json"
    subprocess.run([sys.executable, str(ROOT / "benchmarks" / "concurrency_probe.py"), what,
                    str(out), str(work), *extra], check=True, cwd=work,
                   env={**{k: v for k, v in os.environ.items()
                           if k != "PYTHONDONTWRITEBYTECODE"}, "PYTHONPATH": str(tree)})
    return json.loads(out.read_text())


def _ms(values: list[float], q: float) -> float:
    return float(np.percentile(np.array(values) * 1e3, q))


def main(base: str, rounds: int, seconds: float) -> None:
    work = Path(tempfile.mkdtemp(prefix="wildlift-concurrency-"))
    trees = {"before": work / "base", "after": ROOT}
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach",
                    str(trees["before"]), base], check=True)
    shim = trees["before"] / "exporters" / "commands.py"
    if not shim.exists():
        shim.write_text(_OLD_PLUGINS)
    runs: dict[str, dict[str, list[dict]]] = {k: {} for k in trees}
    try:
        load_store, demo_store = _templates(work / "templates")
        plan = [("load", (str(load_store), str(seconds))),
                ("spread", (str(load_store), str(seconds))), ("held", ()), ("help", ()),
                ("cli", (str(demo_store),))]
        for r in range(rounds):
            for what, extra in plan:
                for name, tree in trees.items():
                    runs[name].setdefault(what, []).append(
                        _probe(tree, what, work / f"{what}-{name}-{r}", *extra))
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                        str(trees["before"])], check=False)
        shutil.rmtree(work, ignore_errors=True)

    def pooled(name: str, what: str, key: str) -> list[float]:
        return [v for run in runs[name][what] for v in run[key]]

    def served(name: str, what: str) -> float:
        return statistics.median(run["served"] for run in runs[name][what])

    def count(name: str, what: str, key: str) -> int:
        return sum(run[key] for run in runs[name][what])

    def group(name: str, what: str) -> str:
        sizes = [run["group"] for run in runs[name][what] if run.get("group")]
        return f"{statistics.median(sizes):.1f}" if sizes else "1 (no grouping)"

    def load_rows(what: str) -> str:
        rows = [f"| served, edits/s (median of runs) | {served('before', what):.1f} | "
                f"{served('after', what):.1f} |"]
        for label, q in (("latency p50, ms", 50), ("latency p95, ms", 95),
                         ("latency max, ms", 100)):
            rows.append(f"| {label} | {_ms(pooled('before', what, 'latency'), q):.0f} | "
                        f"{_ms(pooled('after', what, 'latency'), q):.0f} |")
        rows.append(f"| lost / doubled | {count('before', what, 'lost')} / "
                    f"{count('before', what, 'doubled')} | {count('after', what, 'lost')} / "
                    f"{count('after', what, 'doubled')} |")
        rows.append(f"| requests per transaction | {group('before', what)} | "
                    f"{group('after', what)} |")
        return "\n".join(rows)

    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], check=True,
                          capture_output=True, text=True).stdout.strip()
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    n_load = len(runs["after"]["load"])
    text = f"""## Many annotators at once, side by side

Run with `.venv/bin/python benchmarks/concurrency_bench.py {base} {rounds} {seconds:.0f}`; it
rewrites this section. Machine: {cpu_model()}, {os.cpu_count()} cores. Date: {when}.
Before: {base}; after: {head} with the working tree. Each figure is a process of its own on
its checkout, before and after alternating; rounds: {rounds}.

**8 clients x 10 edits/s for {seconds:.0f} s** (80 offered) through the held store's service
calls (the box tool's edit path; each client on its own track), runs of each: {n_load}. *On the
beat*: the eight clients edit at the same instants, ten times a second (the reliability
test's pattern, and the worst case); *spread*: each client's beat is offset by an eighth
of a period, as people working independently would be.

| on the beat | before | after |
|---|---|---|
{load_rows('load')}

| spread | before | after |
|---|---|---|
{load_rows('spread')}

**Single operations**, ms (p50 / p95):

| operation | before | after |
|---|---|---|
| one edit on a 10,000-frame track, held store | {_ms(pooled('before', 'held', 'latency'), 50):.1f} / {_ms(pooled('before', 'held', 'latency'), 95):.1f} | {_ms(pooled('after', 'held', 'latency'), 50):.1f} / {_ms(pooled('after', 'held', 'latency'), 95):.1f} |
| `wildlift --help`, process start to exit | {_ms(pooled('before', 'help', 'wall'), 50):.0f} / {_ms(pooled('before', 'help', 'wall'), 95):.0f} | {_ms(pooled('after', 'help', 'wall'), 50):.0f} / {_ms(pooled('after', 'help', 'wall'), 95):.0f} |
| `wildlift edit accept` on the demo's store, process start to exit | {_ms(pooled('before', 'cli', 'wall'), 50):.0f} / {_ms(pooled('before', 'cli', 'wall'), 95):.0f} | {_ms(pooled('after', 'cli', 'wall'), 50):.0f} / {_ms(pooled('after', 'cli', 'wall'), 95):.0f} |
"""
    write_section("concurrency", text)
    print(text)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 2,
         float(sys.argv[3]) if len(sys.argv) > 3 else 60.0)
