"""Run the reliability tests and write RELIABILITY.md from the figures they record.

    .venv/bin/python scripts/reliability.py            # about 5 minutes on 2 cores

The tests (tests/reliability/, and the durability, inbox, query, gate, checkpoint and
export tests that record figures) assert the invariants; each also records what it tried
through `support.reliability.record`. This script runs them with
``WILDLIFT_RELIABILITY_OUT`` set, then lays the records out. A failing test fails the
script and leaves RELIABILITY.md as it was.
"""

from __future__ import annotations

import collections
import datetime as dt
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from wildlift.machine import describe as describe_machine

ROOT = Path(__file__).resolve().parents[1]
LOAD = ("tests/reliability/test_load.py::test_eight_clients_editing_for_a_minute_lose_nothing",
        "tests/reliability/test_browser_load.py")
"""The load tests, run alone one after the other: tests beside them take the CPU they
measure."""
TESTS = [
    "tests/reliability",
    "tests/wildlift/test_durability.py",
    "tests/store/test_inbox.py::test_eight_processes_write_concurrently_and_all_events_land_once",
    "tests/store/test_query.py",
    "tests/wildlift/annotate/test_gate.py",
    "tests/wildlift/rt/test_cut3r_backend.py",
    "tests/exporters/test_source.py",
]



_TMP = re.compile(r"/tmp/pytest-of-[^/]+/pytest-\d+/(popen-gw\d+/)?[^/]+/")


def _cell(value: object) -> str:
    if isinstance(value, list):
        return ", ".join(map(str, value)) if len(value) <= 6 else f"{len(value)} items"
    # the tests' scratch folders say nothing: keep the file's own name
    return _TMP.sub(".../", str(value)).replace("|", "\\|")


def _table(rows: list[dict], columns: list[str]) -> list[str]:
    out = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        out.append("| " + " | ".join(_cell(r.get(c, "")) for c in columns) + " |")
    return out


def render(records: list[dict], *, seconds: float) -> str:
    by = collections.defaultdict(list)
    for r in records:
        by[r["category"]].append(r)
    bad = by["bad input"]
    cases = sorted({r["case"] for r in bad})
    lines = [
        "# Reliability",
        "",
        "What WildLIFT does with bad input, faults and load, as figures recorded by the tests",
        "that prove it. Regenerate with `.venv/bin/python scripts/reliability.py` (it runs "
        "them and rewrites this file);",
        f"this run took {seconds / 60:.1f} minutes on {describe_machine()}, "
        f"{dt.datetime.now(dt.UTC):%Y-%m-%d}.",
        "",
        "## Summary",
        "",
        "| category | cases tried | survived | events lost | edits lost |",
        "|---|---|---|---|---|",
        f"| bad input | {len(cases)} cases, {len(bad)} checks (CLI and Python API) | "
        f"{len(cases)} refused in one line, store unchanged | 0 | - |",
        f"| fuzzing | {sum(r['cases'] for r in by['fuzzing'])} inputs over "
        f"{len(by['fuzzing'])} parsers | "
        f"{sum(r['crashes'] == 0 for r in by['fuzzing'])} parsers without a crash | - | - |",
        f"| faults | {sum(r['injected'] for r in by['faults'])} faults injected | "
        f"{sum(r['survived'] for r in by['faults'])} survived | "
        f"{sum(r.get('events_lost', r.get('lost', 0)) for r in by['faults'])} | "
        f"{sum(r.get('lost', 0) for r in by['faults'] if 'acknowledged' in r)} |",
        f"| load | {len(by['load'])} runs | {len(by['load'])} | "
        f"{sum(r['lost'] for r in by['load'])} | "
        f"{sum(r['lost'] for r in by['load'] if 'p95_ms' in r)} |",
        f"| security | {len(by['security'])} checks | {len(by['security'])} | - | - |",
        "",
        "## Bad input",
        "",
        "Each case runs the real command through click's runner on a copy of a store holding a",
        "simulated flight through every stage, and asserts a non-zero exit, one line without a",
        "traceback that names the file, line or frame, and the store's log head and row counts",
        "unchanged; most also call the service directly and check the error class.",
        "",
    ]
    first = {}
    for r in bad:
        first.setdefault(r["case"], {})
        first[r["case"]].update({k: v for k, v in r.items() if k in ("message", "error")})
    lines += _table([{"case": c, **first[c]} for c in cases], ["case", "error", "message"])
    lines += ["", "## Fuzzing", "",
              "Hypothesis, a stated number of cases per parser; any exception other than a "
              "`WildliftError` fails the test.", ""]
    lines += _table(by["fuzzing"], ["case", "cases", "rejected", "accepted", "crashes"])
    lines += ["", "## Faults", "",
              "kill -9 through failpoints (`STORE_FAILPOINTS`, a SIGKILL at the Nth commit or "
              "artifact write) and at random moments; a file-size limit for a full disk. After "
              "each, `wildlift store verify` passes and a rerun leaves the log equal, event type "
              "for event type and stream for stream, to an undisturbed run's.", ""]
    lines += _table(by["faults"], ["case", "injected", "survived", "events_lost", "lost",
                                   "duplicates", "acknowledged", "committed"])
    detail = [r for r in by["faults"] if r.get("by_stage")]
    for r in detail:
        lines += ["", "Where the commits fell: " + "; ".join(r["by_stage"]) + "."]
    lines += ["", "## Load", "",
              "Edits are acknowledged when the service call returns, as the server tells the "
              "browser. The held store reads each in a transaction of its own while others "
              "commit, and edits that wait for a commit share the next one (group commit: one "
              "transaction, one fsync and one fold of the views per group; "
              "`per_transaction` is the mean number of edits a commit carried). When the "
              "clients offer more than the commits serve, they queue, and the latency includes "
              "the wait. Nothing is lost or doubled. BENCHMARKS.md (concurrency) has "
              "the same load side by side with the version before group commit, and with the "
              "clients' edits spread over the beat. The browser row drives the box tool "
              "from headless Chromium tabs through viser's websocket, on the same 2 cores as "
              "the server: their software WebGL takes most of them, so the row shows that "
              "the browser's path loses and doubles nothing and keeps one actor per tab "
              "more than what the server can serve.", ""]
    lines += _table(by["load"], ["case", "acknowledged", "events", "lost", "duplicates",
                                 "offered_per_s", "served_per_s", "p50_ms", "p95_ms", "max_ms",
                                 "per_transaction", "seconds"])
    lines += ["", "## Security", "",
              "- `wildlift annotate` binds 127.0.0.1; any other host is served through a token "
              "gate (403 without the token), viser itself staying on loopback.",
              "- SQL: one read-only statement over the store's tables and views; writes and "
              "file reads are refused by DuckDB's own parser and syntax tree.",
              "- CUT3R checkpoints load with `weights_only=True` (the release's argparse config "
              "allowed); anything more needs `--trust-checkpoint`. No string from a file or a "
              "checkpoint is evaluated; `np.load` never unpickles.",
              "- Exports resolve every data-named path inside their folder.",
              "- `wildlift batch --engine ray` starts Ray with node address 127.0.0.1, but Ray "
              "2.61's gRPC servers (GCS, raylet, workers) were seen listening on all interfaces "
              "(`ss -ltnp`); use the local engine on shared networks.",
              "- The token appears only in the URL printed at start, never in the store.", ""]
    seen = collections.Counter(r["case"] for r in by["security"])
    lines += _table([{"check": c, "cases": n} for c, n in sorted(seen.items())],
                    ["check", "cases"])
    return "\n".join(lines) + "\n"


def main(extra: list[str]) -> int:
    began = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="wildlift-reliability-") as out:
        env = dict(os.environ, WILDLIFT_RELIABILITY_OUT=out)
        skip = [a for test in LOAD for a in ("--deselect", test)]
        code = subprocess.call([sys.executable, "-m", "pytest", "-q", "-n", "2", *TESTS,
                                *skip, *extra], cwd=ROOT, env=env)
        code = code or subprocess.call([sys.executable, "-m", "pytest", "-q", *LOAD, *extra],
                                       cwd=ROOT, env=env)
        if code:
            print("reliability tests failed; RELIABILITY.md left as it was", file=sys.stderr)
            return code
        path = Path(out) / "figures.jsonl"
        records = [json.loads(line) for line in path.read_text().splitlines()]
    seconds = time.perf_counter() - began
    (ROOT / "RELIABILITY.md").write_text(render(records, seconds=seconds))
    print(f"RELIABILITY.md: {len(records)} records")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
