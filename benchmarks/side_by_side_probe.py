"""One measurement of `side_by_side.py`, run with PYTHONPATH set to the checkout being
measured (an earlier commit, or this one); writes JSON.

Usage: python side_by_side_probe.py edits|demo OUT.json WORK_DIR
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

N_FRAMES = 10_000
EDITS = 60


def _fitted_store(path: Path) -> None:
    """Two fitted tracks of 10,000 frames each (one `BoxesFitted` event each)."""
    from wildlift import service
    from wildlift.events import BoxesFitted, video_stream

    service.init_store(path)
    events = [BoxesFitted(video_id="v", run_id="f", track_run_id="t", track_id=t, up="none",
                          boxes=[{"frame": f, "center": [float(f), 0.0, 0.0],
                                  "dims": [2.0, 1.0, 1.0], "quat": [1.0, 0, 0, 0],
                                  "heading_confidence": 0.5, "n_points": 50}
                                 for f in range(N_FRAMES)]).to_new_event(actor="bench")
              for t in (1, 2)]
    with service.open_store(path) as store:
        store.append(video_stream("v"), events)


def _held(path: Path):  # noqa: ANN202 - (context manager, what set_box takes)
    """Hold the store the way this checkout's box tool does."""
    try:
        from wildlift.session import Session
    except ImportError:  # before the redesign: the process-wide registry
        from wildlift.service import holding

        class Lent:
            def __enter__(self):  # noqa: ANN204
                self.cm = holding(path)
                self.cm.__enter__()
                return path

            def __exit__(self, *exc):  # noqa: ANN204
                self.cm.__exit__(*exc)

        return Lent()
    return Session.hold(path)


def edits(out: Path, work: Path) -> None:
    import numpy as np

    from wildlift.annotate import service as annotate
    from wildlift.service import open_for_reading

    store = work / "store"
    _fitted_store(store)
    frames = np.random.default_rng(0).choice(N_FRAMES, EDITS, replace=False).tolist()
    cli = []
    for i, f in enumerate(frames):
        began = time.perf_counter()
        annotate.set_box(store, "v", 1, f, center=[float(i), 1.0, 0.0])
        with open_for_reading(store) as opened:
            row = opened.query("SELECT cx FROM boxes WHERE track_id = 1 AND frame = ?",
                               [f]).to_pylist()[0]
        cli.append(time.perf_counter() - began)
        assert row["cx"] == float(i)
    held = []
    with _held(store) as target:
        for i, f in enumerate(frames):
            began = time.perf_counter()
            annotate.set_box(target, "v", 1, f, center=[float(i), 2.0, 0.0])
            held.append(time.perf_counter() - began)
    out.write_text(json.dumps({"cli": cli, "held": held}))


def demo(out: Path, work: Path) -> None:
    from exporters.demo import demo as run_demo

    began = time.perf_counter()
    result = run_demo(work / "demo")
    wall = time.perf_counter() - began
    out.write_text(json.dumps({
        "wall": wall, "steps": dict(result.seconds),
        "stages": {s.stage: s.seconds for s in result.run.stages}}))


if __name__ == "__main__":
    {"edits": edits, "demo": demo}[sys.argv[1]](Path(sys.argv[2]), Path(sys.argv[3]))
