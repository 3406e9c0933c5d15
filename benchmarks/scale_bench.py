"""A season's archive: how every cost grows from one flight to many; writes the section
``scale`` of BENCHMARKS.md and ``benchmarks/scale.svg``.

Run: .venv/bin/python benchmarks/scale_bench.py [FLIGHTS ...] [--work DIR]
(default sizes 1 4 16; about 10 s a flight to make, then each operation at each size)

One archive (`wildlift.sim.archive`: flights of 2,000 frames and 10 animals, 20 edits
each) grows from size to size; at each, every operation runs in a process of its own
(`scale_probe.py`), which reports its seconds and its peak memory. An operation that
fails or passes its time limit is reported as such and the others go on.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from store_bench import machine, write_section  # noqa: E402

from wildlift.sim.archive import ArchiveSize, make_archive  # noqa: E402

LIMIT_S = 900
"""Per operation and size."""
ROWS = [  # (operation, what it is, how its work grows)
    ("make", "make the archive (per flight added)", "flights added"),
    ("append-random", "append 10,000 events, random (uuid4) ids", "batch (constant)"),
    ("append-ordered", "append 10,000 events, time-ordered (uuid7) ids", "batch (constant)"),
    ("edit", "one box edit, held store, p95", "one edit (constant)"),
    ("snapshot", "snapshot refresh after one edit", "the edited video's changed tables"),
    ("grade-a", "`wildlift query` frames with left flank grade A", "rows matched"),
    ("coverage", "`wildlift query` coverage by species", "tracks"),
    ("as-of", "`wildlift query --as-of` (half-way), count of boxes", "log up to that position"),
    ("verify", "`wildlift store verify`", "log"),
    ("catalog", "catalog export", "views"),
    ("kitti", "KITTI export of one video", "one video (constant)"),
    ("app", "open the box tool on one video", "one video (constant)"),
]


def _probe(operation: str, store: Path, work: Path) -> dict:
    scratch = work / f"probe-{operation}"
    shutil.rmtree(scratch, ignore_errors=True)
    scratch.mkdir(parents=True)
    out = scratch / "out.json"
    try:
        run = subprocess.run(
            [sys.executable, str(ROOT / "benchmarks" / "scale_probe.py"), operation, str(store),
             str(out), str(scratch)], check=False, capture_output=True, text=True,
            timeout=LIMIT_S,
            env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    except subprocess.TimeoutExpired:
        return {"error": f"over {LIMIT_S} s"}
    finally:
        for child in scratch.iterdir():
            if child.name != "out.json":
                shutil.rmtree(child) if child.is_dir() else child.unlink()
    if run.returncode != 0:
        return {"error": (run.stderr.strip().splitlines() or ["failed"])[-1][:120]}
    return json.loads(out.read_text())


def _store_facts(store: Path) -> dict:
    from wildlift.service import open_for_reading

    with open_for_reading(store) as opened:
        row = opened.query("SELECT (SELECT count(*) FROM events) AS events, "
                           "(SELECT count(*) FROM boxes) AS boxes").to_pylist()[0]
    row["gib"] = sum(f.stat().st_size for f in store.rglob("*") if f.is_file()) / 2**30
    return row


def _cell(result: dict, key: str = "seconds") -> str:
    if "error" in result:
        return result["error"]
    value = result[key]
    text = f"{value:.3g}" if value < 100 else f"{value:.0f}"
    return f"{text} ({result['peak_mib']:.0f} MiB)" if "peak_mib" in result else text


def _svg(sizes: list[int], results: dict[int, dict[str, dict]]) -> str:
    """Seconds against flights, both logarithmic, one line per operation."""
    width, height, pad, right = 760, 440, 60, 120
    series = {op: [(n, results[n][op]["seconds"]) for n in sizes
                   if "seconds" in results[n].get(op, {})] for op, _, _ in ROWS}
    values = [s for points in series.values() for _, s in points if s > 0]
    if not values or len(sizes) < 2:
        return ""
    lo, hi = math.log10(min(values)), math.log10(max(values))
    x0, x1 = math.log10(min(sizes)), math.log10(max(sizes))

    def xy(n: int, s: float) -> tuple[float, float]:
        x = pad + (math.log10(n) - x0) / (x1 - x0) * (width - pad - right)
        y = height - pad - (math.log10(s) - lo) / max(hi - lo, 1e-9) * (height - 2 * pad)
        return x, y

    colours = ["#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d",
               "#666666", "#1f78b4", "#b2df8a", "#fb9a99", "#cab2d6"]
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'font-family="sans-serif" font-size="11">',
             f'<rect width="{width}" height="{height}" fill="white"/>',
             f'<text x="{width / 2}" y="{height - 15}" text-anchor="middle">flights '
             f'(2,000 frames, 10 animals each; log)</text>',
             f'<text x="15" y="{height / 2}" transform="rotate(-90 15 {height / 2})" '
             f'text-anchor="middle">seconds (log)</text>']
    for n in sizes:
        x, _ = xy(n, 10 ** lo)
        parts.append(f'<text x="{x:.0f}" y="{height - pad + 15}" text-anchor="middle">{n}</text>')
    for e in range(math.floor(lo), math.ceil(hi) + 1):
        _, y = xy(min(sizes), 10 ** e)
        if pad <= y <= height - pad:
            parts.append(f'<text x="{pad - 5}" y="{y:.0f}" text-anchor="end">1e{e}</text>')
            parts.append(f'<line x1="{pad}" x2="{width - right}" y1="{y:.0f}" y2="{y:.0f}" '
                         f'stroke="#eee"/>')
    labels = []
    for i, (op, points) in enumerate(series.items()):
        if len(points) < 2:
            continue
        colour = colours[i % len(colours)]
        line = " ".join(f"{x:.1f},{y:.1f}" for x, y in (xy(n, s) for n, s in points))
        parts.append(f'<polyline points="{line}" fill="none" stroke="{colour}" '
                     f'stroke-width="2"/>')
        labels.append((*xy(*points[-1]), op, colour))
    below = -math.inf  # labels at the right, top to bottom, never on one another
    for x, y, op, colour in sorted(labels, key=lambda label: label[1]):
        below = max(y + 4, below + 12)
        parts.append(f'<text x="{x + 6:.0f}" y="{below:.0f}" fill="{colour}">{op}</text>')
    parts.append("</svg>")
    return "\n".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("flights", nargs="*", type=int, default=[1, 4, 16])
    parser.add_argument("--work", type=Path, default=None)
    args = parser.parse_args()
    sizes = sorted(set(args.flights))
    work = args.work or Path(tempfile.mkdtemp(prefix="wildlift-scale-"))
    store = work / "archive"
    results: dict[int, dict[str, dict]] = {}
    facts: dict[int, dict] = {}
    made = 0
    for n in sizes:
        began = time.perf_counter()
        report = make_archive(store, ArchiveSize(flights=n - made), first_flight=made)
        seconds = time.perf_counter() - began
        results[n] = {"make": {"seconds": seconds / (n - made)}}
        made = n
        facts[n] = _store_facts(store)
        print(f"{n} flights: {facts[n]} ({report.events} events in {seconds:.0f} s)",
              flush=True)
        for op, _, _ in ROWS[1:]:
            if op == "snapshot":
                continue
            results[n][op] = _probe(op, store, work)
            print(f"  {op}: {results[n][op]}", flush=True)
        edit = results[n]["edit"]
        results[n]["snapshot"] = ({"seconds": edit["snapshot_seconds"]} if "error" not in edit
                                  else edit)
    header = "| operation (grows with) | " + " | ".join(f"{n} flights" for n in sizes) + " |"
    lines = [header, "|---|" + "---|" * len(sizes)]
    lines.append("| events / boxes / store size | " + " | ".join(
        f"{facts[n]['events']:,} / {facts[n]['boxes']:,} / {facts[n]['gib']:.2f} GiB"
        for n in sizes) + " |")
    for op, what, grows in ROWS:
        cells = [_cell(results[n].get(op, {"error": "not run"})) for n in sizes]
        lines.append(f"| {what} ({grows}) | " + " | ".join(cells) + " |")
    ratios = " | ".join(
        f"random {results[n]['append-random'].get('ratio', float('nan')):.2f}, ordered "
        f"{results[n]['append-ordered'].get('ratio', float('nan')):.2f}" for n in sizes)
    lines.append(f"| append ratio vs a bare INSERT into a table of the same rows | {ratios} |")
    svg = _svg(sizes, results)
    if svg:
        (ROOT / "benchmarks" / "scale.svg").write_text(svg)
    text = f"""## A season's archive: cost against size

Run with `.venv/bin/python benchmarks/scale_bench.py {' '.join(map(str, sizes))}`; it
rewrites this section and `benchmarks/scale.svg`. Machine: {machine()}. Date:
{dt.datetime.now(dt.UTC).date().isoformat()}.

Each cell is seconds (peak memory of the process), each operation a process of its own on
the archive as it grew: flights of 2,000 frames with 10 animals and 20 edits each, made by
`wildlift.sim.archive` (no video rendered, no model run; every frame shares one depth
artifact). The edit row is the p95 of 30 edits at random tracks and frames.

{chr(10).join(lines)}

![seconds against flights](benchmarks/scale.svg)
"""
    write_section("scale", text)
    print(text)


if __name__ == "__main__":
    main()
