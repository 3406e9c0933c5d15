"""One measurement of `concurrency_bench.py`, run with PYTHONPATH set to the checkout being
measured (an earlier commit, or this one); writes JSON.

Usage: python concurrency_probe.py load|spread|held|help|cli OUT.json WORK_DIR [STORE [SECONDS]]

- load: 8 clients, each offering 10 edits a second for SECONDS on its own track of STORE
  (a copy), through the held store's service calls, as the box tool makes them, all on
  the same beat (eight edits at once, ten times a second: as tests/reliability/test_load.py);
- spread: the same, each client's beat offset by an eighth of a period (the edits evenly
  spread, as independent people would make them);
- held: 60 edits at random frames of a 10,000-frame track, through the held store;
- help: ``wildlift --help``, process start to exit (8 runs);
- cli: ``wildlift edit accept`` on STORE (a copy), process start to exit (8 runs).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

CLIENTS, RATE = 8, 10.0
# The console script's own body: what `wildlift ...` runs.
CLI = "import sys; from wildlift.cli import main; sys.exit(main())"


def load(out: Path, work: Path, template: Path, seconds: float, *, spread: bool = False
         ) -> None:
    import numpy as np

    from wildlift import service
    from wildlift.annotate import service as annotate
    from wildlift.session import Session

    store = work / "store"
    shutil.copytree(template, store)
    with service.open_for_reading(store) as opened:
        rows = opened.query("SELECT track_id, min(frame) AS frame FROM boxes GROUP BY 1 "
                            "ORDER BY 1").to_pylist()
    targets = [(rows[c % len(rows)]["track_id"], rows[c % len(rows)]["frame"])
               for c in range(CLIENTS)]
    acked: list[list[tuple[int, float]]] = [[] for _ in range(CLIENTS)]
    start = threading.Barrier(CLIENTS + 1)

    def client(c: int) -> None:
        track, frame = targets[c]
        start.wait()
        t0, n = time.perf_counter(), 0
        while (now := time.perf_counter()) - t0 < seconds:
            due = t0 + (n + (c / CLIENTS if spread else 0.0)) / RATE
            if due > now:
                time.sleep(due - now)
            seq = c * 1_000_000 + n
            began = time.perf_counter()
            annotate.set_box(held, "v", track, frame, center=[float(seq), 0.0, 0.0])
            acked[c].append((seq, time.perf_counter() - began))
            n += 1

    with Session.hold(store) as held:
        recorder = held.store.recorder
        first = held.store.head_position()
        counts = list(getattr(recorder, "commit_counts", (0, 0)))
        threads = [threading.Thread(target=client, args=(c,)) for c in range(CLIENTS)]
        for t in threads:
            t.start()
        start.wait()
        began = time.perf_counter()
        for t in threads:
            t.join()
        elapsed = time.perf_counter() - began
        after = list(getattr(recorder, "commit_counts", (0, 0)))
    with service.open_for_reading(store) as opened:
        payloads = opened.query("SELECT payload FROM events WHERE event_type = 'BoxSet' AND "
                                "global_position > ?", [first]).to_pylist()
    stored: dict[int, int] = {}
    for p in payloads:
        seq = int(json.loads(p["payload"])["center"][0])
        stored[seq] = stored.get(seq, 0) + 1
    sent = {seq for mine in acked for seq, _ in mine}
    latency = np.array([s for mine in acked for _, s in mine])
    transactions = after[0] - counts[0]
    out.write_text(json.dumps({
        "served": len(sent) / elapsed, "acknowledged": len(sent),
        "lost": len(sent - set(stored)), "doubled": sum(v > 1 for v in stored.values()),
        "latency": latency.tolist(),
        "group": (after[1] - counts[1]) / transactions if transactions else None}))


def held(out: Path, work: Path) -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    from side_by_side_probe import edits

    edits(out, work)
    out.write_text(json.dumps({"latency": json.loads(out.read_text())["held"]}))


def _runs(args: list[str], n: int = 8) -> list[float]:
    # One run first, unmeasured: it writes the bytecode caches an installed package has.
    subprocess.run([sys.executable, "-c", CLI, *args], check=True, capture_output=True)
    times = []
    for _ in range(n):
        began = time.perf_counter()
        subprocess.run([sys.executable, "-c", CLI, *args], check=True, capture_output=True)
        times.append(time.perf_counter() - began)
    return times


def help_(out: Path, work: Path) -> None:
    out.write_text(json.dumps({"wall": _runs(["--help"])}))


def cli(out: Path, work: Path, template: Path) -> None:
    store = work / "store"
    shutil.copytree(template, store)
    from wildlift import service

    with service.open_for_reading(store) as opened:
        frames = [r["frame"] for r in opened.query(
            "SELECT frame FROM boxes WHERE track_id = (SELECT min(track_id) FROM boxes) "
            "ORDER BY frame LIMIT 8").to_pylist()]
        track = opened.query("SELECT min(track_id) AS t FROM boxes").to_pylist()[0]["t"]
    times = []
    subprocess.run([sys.executable, "-c", CLI, "--help"], check=True, capture_output=True)
    subprocess.run([sys.executable, "-c", CLI, "edit", "accept", "--store", str(store), "v",
                    str(track), str(frames[-1])], check=True, capture_output=True)  # caches
    for frame in frames:
        began = time.perf_counter()
        subprocess.run([sys.executable, "-c", CLI, "edit", "accept", "--store", str(store),
                        "v", str(track), str(frame)], check=True, capture_output=True)
        times.append(time.perf_counter() - began)
    out.write_text(json.dumps({"wall": times}))


if __name__ == "__main__":
    what, out_path, work_dir = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])
    if what in ("load", "spread"):
        load(out_path, work_dir, Path(sys.argv[4]), float(sys.argv[5]), spread=what == "spread")
    elif what == "cli":
        cli(out_path, work_dir, Path(sys.argv[4]))
    else:
        {"held": held, "help": help_}[what](out_path, work_dir)
