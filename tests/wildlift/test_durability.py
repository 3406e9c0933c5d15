"""kill -9 the writer at random moments: every acknowledged event survives, none is partial."""

from __future__ import annotations

import collections
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from wildlift import service
from wildlift.cli import main

WRITER = Path(__file__).parents[1] / "support" / "crash_writer.py"
TEXT_RE = re.compile(r"^c(\d+)-b(\d+)-(\d+)/(\d+)$")


def _run_and_kill(store_path: Path, cycle: int, rng: random.Random, threads: int = 1,
                  counts: list[tuple[int, int]] | None = None) -> set[tuple[int, int, int]]:
    writer = subprocess.Popen(
        [sys.executable, str(WRITER), str(store_path), str(cycle), str(threads)],
        stdout=subprocess.PIPE,
        text=True,
    )
    acked: set[tuple[int, int, int]] = set()
    first_ack = threading.Event()

    def collect() -> None:
        for line in writer.stdout:
            if line.startswith("ack"):
                _, c, b, n, *grouped = line.split()
                acked.add((int(c), int(b), int(n)))
                if grouped and counts is not None:
                    counts.append((int(grouped[0]), int(grouped[1])))
                first_ack.set()

    reader = threading.Thread(target=collect)
    reader.start()
    # Kill only once it is writing: on a loaded machine opening the store can take longer
    # than the random pause, and a kill before the first append proves nothing.
    assert first_ack.wait(120), "the writer did not start appending"
    time.sleep(rng.uniform(0.05, 0.8))
    os.kill(writer.pid, signal.SIGKILL)
    writer.wait()
    reader.join()
    return acked


@pytest.mark.slow
@pytest.mark.parametrize("threads", [1, 4], ids=["one writer thread", "grouped commits"])
def test_kill_9_loses_no_acknowledged_event_and_leaves_no_partial_batch(tmp_path, threads):
    store_path = tmp_path / "store"
    assert service.init_store(store_path)
    rng = random.Random(20261213 + threads)
    all_acked: set[tuple[int, int, int]] = set()
    counts: list[tuple[int, int]] = []
    for cycle in range(8):
        all_acked |= _run_and_kill(store_path, cycle, rng, threads, counts)
        with service.open_store(store_path) as store:  # the file opens after every crash
            found = collections.Counter()
            sizes = {}
            for event in store.read():
                c, b, _, n = map(int, TEXT_RE.match(event.payload["text"]).groups())
                found[(c, b)] += 1
                sizes[(c, b)] = n
            assert all(found[key] == sizes[key] for key in found), "a batch is partial"
            missing = {(c, b) for c, b, _ in all_acked} - set(found)
            assert not missing, f"acknowledged batches lost: {sorted(missing)[:5]}"
            assert store.verify().ok
    assert len(all_acked) >= 8  # the loop did real work between kills
    if threads > 1:  # the kills fell on grouped commits: transactions carried several
        requests, transactions = max(counts)
        assert requests > transactions, counts[-3:]

    result = CliRunner().invoke(main, ["store", "verify", "--store", str(store_path)])
    assert result.exit_code == 0, result.output
    assert "FAULT" not in result.output
