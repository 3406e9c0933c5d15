"""Load: eight annotators editing at once for a minute, through one held store.

Each simulated client runs in its own thread and tries to make 10 edits a second on its
own track, through the same service calls the annotation server makes for a browser
(`wildlift.annotate.service` on a store the process holds), all on the same beat. An edit is
acknowledged when the call returns; afterwards every acknowledged edit must be in the log
exactly once, and edits that met must have shared commits.
The figures (offered and served rate, latency percentiles) go to RELIABILITY.md.
"""

from __future__ import annotations

import collections
import json
import os
import threading
import time

import numpy as np
import pytest
from support.reliability import record
from support.sim import fitted_store

from wildlift import service
from wildlift.annotate import service as annotate
from wildlift.rt.track import TrackerConfig
from wildlift.session import Session
from wildlift.sim import simulate

pytestmark = pytest.mark.slow
CLIENTS = 8
RATE = 10.0  # edits per second per client
SECONDS = float(os.environ.get("WILDLIFT_LOAD_SECONDS", "60"))


def test_eight_clients_editing_for_a_minute_lose_nothing(tmp_path):
    flight = tmp_path / "f"
    simulate(flight, "zebra-herd", 0, frames=8, size=(256, 144))
    store = tmp_path / "s"
    # One track per client, as one annotator per track: the paper's tracker, with no
    # stitching, leaves this 8-frame herd of 7 in more pieces than there are clients.
    fitted_store(flight, store, "v", TrackerConfig.paper())
    with service.open_for_reading(store) as opened:
        rows = opened.query("SELECT track_id, min(frame) AS frame FROM boxes GROUP BY 1 "
                            "ORDER BY 1").to_pylist()
    assert len(rows) >= CLIENTS, f"{len(rows)} tracks for {CLIENTS} clients"
    targets = [(rows[c % len(rows)]["track_id"], rows[c % len(rows)]["frame"])
               for c in range(CLIENTS)]
    acked: list[list[tuple[int, float]]] = [[] for _ in range(CLIENTS)]
    failures: list[BaseException] = []
    start = threading.Barrier(CLIENTS + 1)

    def client(c: int) -> None:
        track, frame = targets[c]
        start.wait()
        t0 = time.perf_counter()
        n = 0
        while (now := time.perf_counter()) - t0 < SECONDS:
            due = t0 + n / RATE
            if due > now:
                time.sleep(due - now)
            seq = c * 1_000_000 + n
            began = time.perf_counter()
            try:
                annotate.set_box(held, "v", track, frame, center=[float(seq), 0.0, 0.0])
            except BaseException as error:  # noqa: BLE001 - reported after the run
                failures.append(error)
                return
            acked[c].append((seq, time.perf_counter() - began))
            n += 1

    with Session.hold(store) as held:
        counts = list(held.store.recorder.commit_counts)
        threads = [threading.Thread(target=client, args=(c,)) for c in range(CLIENTS)]
        for t in threads:
            t.start()
        start.wait()
        began = time.perf_counter()
        for t in threads:
            t.join()
        elapsed = time.perf_counter() - began
        transactions, requests = (now - then for now, then in
                                  zip(held.store.recorder.commit_counts, counts, strict=True))
    assert not failures, failures[:3]
    with service.open_for_reading(store) as opened:
        payloads = opened.query("SELECT payload FROM events WHERE event_type = 'BoxSet'"
                                ).to_pylist()
    stored = collections.Counter(int(json.loads(p["payload"])["center"][0]) for p in payloads)
    sent = {seq for client_acks in acked for seq, _ in client_acks}
    assert sent <= set(stored), f"lost: {sorted(sent - set(stored))[:10]}"
    assert max(stored.values()) == 1, "an edit was stored twice"
    assert set(stored) == sent  # nothing stored that was not acknowledged either
    latency = np.array([s for client_acks in acked for _, s in client_acks]) * 1e3
    result = service.verify(store)
    assert result.ok, result
    # Edits that meet share a commit (eight clients on one beat always meet).
    assert requests > transactions
    record("load", f"{CLIENTS} annotators x {RATE:.0f} edits/s for {SECONDS:.0f} s "
           "(held store, the server's edit path)", clients=CLIENTS,
           offered_per_s=CLIENTS * RATE, served_per_s=round(len(sent) / elapsed, 1),
           acknowledged=len(sent), lost=0, duplicates=0,
           p50_ms=round(float(np.percentile(latency, 50)), 1),
           p95_ms=round(float(np.percentile(latency, 95)), 1),
           max_ms=round(float(latency.max()), 1),
           per_transaction=round(requests / transactions, 2))
