"""This checkout against an earlier commit, side by side: edit latency on a 10,000-frame
track (a CLI edit, and an edit through the held store as the box tool makes it), the
pipeline's stages in frames per second, and the demo's wall time; writes the section
``side-by-side-BASE`` of BENCHMARKS.md.

Run: .venv/bin/python benchmarks/side_by_side.py BASE_COMMIT "what changed" [ROUNDS]
(about 4 minutes a round)

Each measurement (`side_by_side_probe.py`) runs in its own process with PYTHONPATH on one
checkout (a git worktree of BASE_COMMIT, or this one), alternating base, this, base,
this, so that both see the same machine. The store-session redesign was measured this
way against 060f1b8 (its section is kept as it was written).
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from store_bench import cpu_model, write_section  # noqa: E402

FRAMES = 200


def _probe(tree: Path, what: str, work: Path) -> dict:
    work.mkdir(parents=True)
    out = work / "out.json"
    subprocess.run([sys.executable, str(ROOT / "benchmarks" / "side_by_side_probe.py"), what,
                    str(out), str(work)], check=True, cwd=work,
                   env={**os.environ, "PYTHONPATH": str(tree)})
    return json.loads(out.read_text())


def _ms(values: list[float]) -> str:
    v = sorted(values)
    return f"{statistics.median(v) * 1e3:.1f} / {v[int(0.95 * (len(v) - 1))] * 1e3:.1f}"


def main(base: str, change: str, rounds: int) -> None:
    ROUNDS = {"edits": rounds, "demo": rounds}  # noqa: N806 - read like the constant it was
    work = Path(tempfile.mkdtemp(prefix="wildlift-side-by-side-"))
    trees = {"before": work / "base", "after": ROOT}
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach",
                    str(trees["before"]), base], check=True)
    runs: dict[str, dict[str, list[dict]]] = {k: {"edits": [], "demo": []} for k in trees}
    try:
        for what in ("edits", "demo"):
            for r in range(ROUNDS[what]):
                for name, tree in trees.items():
                    runs[name][what].append(_probe(tree, what, work / f"{what}-{name}-{r}"))
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                        str(trees["before"])], check=False)
        shutil.rmtree(work, ignore_errors=True)

    def edits(name: str, kind: str) -> list[float]:
        return [s for run in runs[name]["edits"] for s in run[kind]]

    def median(name: str, key: str, sub: str | None = None) -> float:
        return statistics.median(run[key] if sub is None else run[key][sub]
                                 for run in runs[name]["demo"])

    def paired(key: str, sub: str | None = None) -> float:
        """The median over rounds of before / after, each round's two runs side by side
        (the host's drift between rounds cancels)."""
        pick = (lambda run: run[key]) if sub is None else (lambda run: run[key][sub])  # noqa: E731
        return statistics.median(pick(b) / pick(a) for b, a in zip(
            runs["before"]["demo"], runs["after"]["demo"], strict=True))

    stages = list(runs["after"]["demo"][0]["stages"])
    stage_rows = "\n".join(
        f"| {s} | {FRAMES / median('before', 'stages', s):,.0f} | "
        f"{FRAMES / median('after', 'stages', s):,.0f} | {paired('stages', s):.2f}x |"
        for s in stages)
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], check=True,
                          capture_output=True, text=True).stdout.strip()
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    n = len(edits("after", "cli"))
    text = f"""## {change}, side by side

Run with `.venv/bin/python benchmarks/side_by_side.py {base} "{change}" {rounds}`; it
rewrites this section. Machine: {cpu_model()}, {os.cpu_count()} cores. Date: {when}.
Before: {base}; after: {head} with the working tree. Each measurement is its own process
on its checkout, alternating before and after: {ROUNDS['edits']} rounds of edits,
{ROUNDS['demo']} demos each.

**Edits on a 10,000-frame track** (two fitted tracks of 10,000 frames; `set_box` at
{n // ROUNDS['edits']} random frames per round), ms, p50 / p95:

| edit | before | after |
|---|---|---|
| CLI-style: the service call by store path, then a read of the changed row | {_ms(edits('before', 'cli'))} | {_ms(edits('after', 'cli'))} |
| through the held store (the box tool's path) | {_ms(edits('before', 'held'))} | {_ms(edits('after', 'held'))} |

**`wildlift demo`** (`mixed`, 512x288, {FRAMES} frames), median of {ROUNDS['demo']}: before
{median('before', 'wall'):.1f} s, after {median('after', 'wall'):.1f} s wall (paired ratio
before / after {paired('wall'):.2f}x; above 1 is faster). Its pipeline stages in frames per
second (reconstruct and segment are the emulators: unless the change touched them, their
ratio shows the machine's noise):

| stage | before | after | speed ratio (paired) |
|---|---|---|---|
{stage_rows}
"""
    write_section(f"side-by-side-{base}", text)
    print(text)


if __name__ == "__main__":
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 3)
