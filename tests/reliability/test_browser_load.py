"""Load through the browser's own path: several tabs of headless Chromium click the box
tool at once, through viser's websocket, for 10 seconds.

Each tab has its own track and frame and clicks Accept and Reject in turn. An edit is
acknowledged when its tab shows the track's new version (the "Selected" panel), as a
person would see it; the tabs click in one round and then wait for their acknowledgements,
so the server has one edit of every tab in flight at once. Afterwards every acknowledged
edit must be in the log exactly once, with its tab's actor. The figures go to
RELIABILITY.md. The tabs render their WebGL in software on the machine that serves them,
so on a small machine the browsers, not the server, set the pace.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
from support import browser as ui
from support.reliability import record
from support.sim import fitted_store

from wildlift.events import track_stream
from wildlift.rt.track import TrackerConfig
from wildlift.session import Session

pytestmark = pytest.mark.slow

TABS = 4
SECONDS = float(os.environ.get("WILDLIFT_BROWSER_LOAD_SECONDS", "10"))
VIDEO = "herd"
READY = "Accept"


def test_browser_tabs_editing_at_once_lose_nothing(tmp_path):
    import viser

    from wildlift.annotate.app import AnnotationApp
    from wildlift.sim import simulate

    flight, store = tmp_path / "flight", tmp_path / "store"
    simulate(flight, "zebra-herd", 0, frames=8, size=(256, 144))
    fitted_store(flight, store, VIDEO, TrackerConfig.paper())
    with ui.chromium() as browser, Session.hold(store) as held:
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        app = AnnotationApp(held, VIDEO, server, max_points=20_000)
        try:
            targets = [(r["track_id"], r["frame"]) for r in held.rows(
                "SELECT track_id, min(frame) AS frame FROM boxes WHERE video_id = ? "
                "GROUP BY 1 ORDER BY 1", [VIDEO])][:TABS]
            assert len(targets) == TABS, targets
            tabs = [ui.open_client(browser, server, ready=READY) for _ in targets]
            for (page, _), (track, frame) in zip(tabs, targets, strict=True):
                ui.go_to(page, track, frame)
            first = held.store.head_position()
            latencies: list[float] = []
            sent = 0
            began = time.perf_counter()
            while time.perf_counter() - began < SECONDS:
                verdict = "Accept" if sent % 2 == 0 else "Reject"
                clicked = []
                for (page, _), (track, _) in zip(tabs, targets, strict=True):
                    version = held.stream_version(track_stream(VIDEO, track))
                    ui.click(page, verdict)
                    clicked.append((page, version + 1, time.perf_counter()))
                for page, version, at in clicked:
                    ui.wait_until(lambda page=page, version=version:
                                  ui.shows_version(page, version), timeout=30,
                                  message=f"version {version} shown")
                    latencies.append(time.perf_counter() - at)
                sent += 1
            elapsed = time.perf_counter() - began
            rows = held.rows("SELECT stream_id, actor, count(*) AS n FROM events WHERE "
                             "global_position > ? AND event_type = 'BoxReviewed' GROUP BY ALL",
                             [first])
            clients = {c.client_id for _, c in tabs}
        finally:
            app.close()
            server.stop()
    acknowledged = len(latencies)
    assert sum(r["n"] for r in rows) == acknowledged  # nothing lost, nothing doubled
    by_stream = {r["stream_id"]: r for r in rows}
    assert set(by_stream) == {track_stream(VIDEO, t) for t, _ in targets}
    assert all(r["n"] == sent for r in rows)
    # Each tab's edits carry its own actor: four tabs, four actors.
    assert len({r["actor"] for r in rows}) == TABS
    assert all(r["actor"].rsplit("-", 1)[-1].isdigit() for r in rows), rows
    assert {int(r["actor"].rsplit("-", 1)[-1]) for r in rows} == clients
    ms = np.array(latencies) * 1e3
    record("load", f"{TABS} browser tabs clicking at once for {SECONDS:.0f} s (headless "
           "Chromium through viser's websocket)", clients=TABS,
           served_per_s=round(acknowledged / elapsed, 1), acknowledged=acknowledged, lost=0,
           duplicates=0, p50_ms=round(float(np.percentile(ms, 50)), 1),
           p95_ms=round(float(np.percentile(ms, 95)), 1), max_ms=round(float(ms.max()), 1))
