"""One operation of `scale_bench.py` on an archive store, in a process of its own (so its
peak memory is its own); writes JSON ``{seconds, peak_mib, ...}``.

Usage: python scale_probe.py OPERATION STORE OUT.json WORK_DIR
"""

from __future__ import annotations

import json
import shutil
import statistics
import sys
import time
import uuid
from pathlib import Path

import numpy as np

GRADE_A = ("SELECT DISTINCT video_id, frame FROM face_visibility WHERE face = 'left' AND "
           "grade = 'A'")
COVERAGE = ('SELECT t.class, count(*) AS tracks, avg(c.c_left) AS left_coverage, '
            'avg(c.c_right) AS right_coverage FROM coverage c JOIN tracklets t USING '
            '(video_id, track_id) GROUP BY 1 ORDER BY 1')
BATCH = 10_000


def _notes(n: int, ordered: bool) -> list:
    from store import uuid7
    from wildlift.events import NoteAdded

    return [NoteAdded(video_id="flight0000", text=f"note {i}", track_id=1, frame=i)
            .to_new_event(actor="user:bench", event_id=uuid7() if ordered else uuid.uuid4())
            for i in range(n)]


def append(store: Path, work: Path, ordered: bool) -> dict:
    """Batches of 10,000 into a copy of the archive's log, beside a bare INSERT into a
    table of the same rows in the same file, interleaved."""
    import duckdb
    from store_bench import raw_insert

    from store import DuckDBRecorder
    from wildlift.registry import schema_registry

    copy = work / "events.duckdb"
    shutil.copy(store / "events.duckdb", copy)
    recorder = DuckDBRecorder(copy, schema_registry())
    # The bare table holds the same rows in the same file: what an INSERT into a log of
    # this size costs with nothing else to do.
    raw = duckdb.connect(str(copy))
    raw.execute("CREATE TABLE bare AS SELECT * FROM events")
    ours, bare = [], []
    for k in range(4):
        events = _notes(BATCH, ordered)
        began = time.perf_counter()
        recorder.append(f"video:bench{k}", events)
        ours.append(time.perf_counter() - began)
        first = raw.execute("SELECT max(global_position) + 1 FROM bare").fetchall()[0][0]
        bare.append(raw_insert(raw, _notes(BATCH, ordered), first))
    raw.close()
    recorder.close()
    o, b = statistics.median(ours[1:]), statistics.median(bare[1:])
    return {"seconds": o, "bare_seconds": b, "ratio": b / o}


def edit(store: Path, work: Path) -> dict:
    """30 box edits at random frames of random tracks, through a held store; then the
    snapshot refresh after one more edit (the box tool's: one video's)."""
    from wildlift.annotate import service as annotate
    from wildlift.session import Session

    rng = np.random.default_rng(7)
    with Session.hold(store) as held:
        videos = [r["video_id"] for r in held.query("SELECT video_id FROM videos").to_pylist()]
        times = []
        for i in range(31):
            video = videos[int(rng.integers(len(videos)))]
            track, frame = int(rng.integers(1, 11)), int(rng.integers(0, 2000))
            began = time.perf_counter()
            annotate.set_box(held, video, track, frame, center=[float(i), 0.5, 0.7])
            times.append(time.perf_counter() - began)
        held.store.write_snapshot()
        annotate.set_box(held, videos[0], 1, 0, center=[0.0, 0.5, 0.7])
        began = time.perf_counter()
        held.store.write_snapshot()
        snapshot = time.perf_counter() - began
    ms = np.array(times[1:]) * 1e3
    return {"seconds": float(np.percentile(ms, 95)) / 1e3, "p50_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)), "snapshot_seconds": snapshot}


def query(store: Path, work: Path, sql: str, as_of: bool = False) -> dict:
    from wildlift import service

    position = None
    if as_of:
        with service.open_for_reading(store) as opened:
            position = opened.head_position() // 2
    began = time.perf_counter()
    result = service.query(store, sql, as_of=None if position is None else str(position))
    return {"seconds": time.perf_counter() - began, "rows": len(result.rows)}


def verify(store: Path, work: Path) -> dict:
    from wildlift import service

    began = time.perf_counter()
    report = service.verify(store)
    return {"seconds": time.perf_counter() - began, "ok": report.ok}


def catalog(store: Path, work: Path) -> dict:
    from exporters.catalog import export_catalog

    began = time.perf_counter()
    result = export_catalog(store, work / "catalog")
    return {"seconds": time.perf_counter() - began, "boxes": result.n_boxes}


def kitti(store: Path, work: Path) -> dict:
    from exporters.kitti import export_kitti
    from exporters.source import load_export

    began = time.perf_counter()
    data = load_export(store, ["flight0000"])
    result = export_kitti(data, work / "kitti", store_path=store)
    return {"seconds": time.perf_counter() - began, "boxes": result.n_boxes}


def app(store: Path, work: Path) -> dict:
    import viser

    from wildlift.annotate.app import AnnotationApp
    from wildlift.session import Session

    began = time.perf_counter()
    with Session.hold(store) as held:
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        try:
            opened = AnnotationApp(held, "flight0000", server, poll_s=None)
            seconds = time.perf_counter() - began
            opened.close()
        finally:
            server.stop()
    return {"seconds": seconds}


def _peak_mib() -> float:
    """This process's peak resident memory. Not ``ru_maxrss``: Linux carries it over an
    exec from the forked parent, so a small probe would report the bench's own."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise OSError("no VmHWM in /proc/self/status")


OPERATIONS = {
    "append-random": lambda s, w: append(s, w, ordered=False),
    "append-ordered": lambda s, w: append(s, w, ordered=True),
    "edit": edit,
    "grade-a": lambda s, w: query(s, w, GRADE_A),
    "coverage": lambda s, w: query(s, w, COVERAGE),
    "as-of": lambda s, w: query(s, w, "SELECT count(*) AS n FROM boxes", as_of=True),
    "verify": verify,
    "catalog": catalog,
    "kitti": kitti,
    "app": app,
}


if __name__ == "__main__":
    operation, store_path, out_path, work_dir = sys.argv[1:5]
    sys.path.insert(0, str(Path(__file__).parent))
    result = OPERATIONS[operation](Path(store_path), Path(work_dir))
    result["peak_mib"] = _peak_mib()
    Path(out_path).write_text(json.dumps(result))
