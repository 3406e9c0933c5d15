"""Event-store benchmarks; writes its section of BENCHMARKS.md. Run: .venv/bin/python benchmarks/store_bench.py

Every speed figure is a ratio against a baseline run side by side in the same process,
interleaved batch by batch so both see the same machine.
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import re
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import duckdb
import numpy as np
import orjson
import pyarrow as pa

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from store import AppendBatch, DuckDBRecorder, NewEvent, Store, write_segment  # noqa: E402
from store.events import LOG_SCHEMA  # noqa: E402
from wildlift.events import NoteAdded, video_stream  # noqa: E402
from wildlift.machine import cpu_model  # noqa: E402, F401 (the other benchmarks import it from here)
from wildlift.registry import schema_registry  # noqa: E402
from wildlift.views import projectors  # noqa: E402

BATCH = 10_000
REGISTRY = schema_registry()
RAW_DDL = (
    "CREATE TABLE bare (global_position BIGINT, event_id UUID, stream_id VARCHAR, "
    "stream_version BIGINT, event_type VARCHAR, schema_version INTEGER, payload JSON, "
    "actor VARCHAR, recorded_at TIMESTAMPTZ, correlation_id VARCHAR, causation_id VARCHAR)"
)


def notes(n: int, start: int = 0) -> list[NewEvent]:
    return [
        NoteAdded(video_id="v1", text=f"note {i}", track_id=i % 17, frame=i).to_new_event(
            actor="pipeline:bench@1"
        )
        for i in range(start, start + n)
    ]


def raw_insert(con: duckdb.DuckDBPyConnection, events: list[NewEvent], first: int) -> float:
    """The least any writer must do: serialise, build Arrow, INSERT, COMMIT."""
    t = time.perf_counter()
    n = len(events)
    ids = b"".join(e.event_id.bytes for e in events)
    table = pa.table(
        {
            "global_position": pa.array(np.arange(first, first + n)),
            "event_id": pa.ExtensionArray.from_storage(
                pa.uuid(),
                pa.FixedSizeBinaryArray.from_buffers(pa.binary(16), n, [None, pa.py_buffer(ids)]),
            ),
            "stream_id": pa.array(["video:v1"] * n),
            "stream_version": pa.array(np.arange(first, first + n)),
            "event_type": pa.array([e.event_type for e in events]),
            "schema_version": pa.array([e.schema_version for e in events], pa.int32()),
            "payload": pa.array(
                [orjson.dumps(e.payload, option=orjson.OPT_SORT_KEYS).decode() for e in events]
            ),
            "actor": pa.array([e.actor for e in events]),
            "recorded_at": pa.array(
                np.full(n, time.time_ns() // 1000), LOG_SCHEMA.field("recorded_at").type
            ),
            "correlation_id": pa.array([None] * n, pa.string()),
            "causation_id": pa.array([None] * n, pa.string()),
        }
    )
    return time.perf_counter() - t + raw_prebuilt(con, table)


def raw_prebuilt(con: duckdb.DuckDBPyConnection, table: pa.Table) -> float:
    t = time.perf_counter()
    con.register("_raw", table)
    con.execute("BEGIN TRANSACTION")
    con.execute("INSERT INTO bare SELECT * FROM _raw")
    con.execute("COMMIT")
    con.unregister("_raw")
    return time.perf_counter() - t


def bench_append(work: Path, batches: int, preload: int) -> dict[str, float]:
    work.mkdir(parents=True)
    ours = DuckDBRecorder(work / "ours.duckdb", REGISTRY)
    raw = duckdb.connect(str(work / "raw.duckdb"))
    raw.execute(RAW_DDL)
    for k in range(preload // BATCH):  # both logs start at the same size
        events = notes(BATCH, k * BATCH)
        ours.append(f"video:pre{k}", events)
        raw_insert(raw, notes(BATCH, k * BATCH), k * BATCH + 1)
    t_ours, t_raw = [], []
    for k in range(batches):
        a, b = notes(BATCH), notes(BATCH)
        start = time.perf_counter()
        ours.append(f"video:b{k}", a)
        t_ours.append(time.perf_counter() - start)
        t_raw.append(raw_insert(raw, b, preload + k * BATCH + 1))
    ours.close()
    raw.close()
    ours_rate = BATCH / statistics.median(t_ours)
    raw_rate = BATCH / statistics.median(t_raw)
    return {"ours": ours_rate, "raw": raw_rate, "ratio": ours_rate / raw_rate}


def bench_prebuilt(work: Path, batches: int) -> float:
    """Insert-only baseline: a prebuilt Arrow table, nothing else."""
    raw = duckdb.connect(str(work / "prebuilt.duckdb"))
    raw.execute(RAW_DDL)
    tables = []
    for k in range(batches):
        cur = duckdb.connect()
        cur.execute(RAW_DDL)
        raw_insert(cur, notes(BATCH), k * BATCH + 1)
        tables.append(cur.sql("SELECT * FROM bare").to_arrow_table())
        cur.close()
    times = [raw_prebuilt(raw, table) for table in tables]
    raw.close()
    return BATCH / statistics.median(times)


def bench_latency(work: Path, n: int) -> dict[str, float]:
    rec = DuckDBRecorder(work / "latency.duckdb", REGISTRY)
    times = []
    for i, event in enumerate(notes(n)):
        start = time.perf_counter()
        rec.append(video_stream("v1"), [event], expected_version=i)
        times.append(time.perf_counter() - start)
    rec.close()
    ms = np.array(times) * 1000
    return {"p50": float(np.percentile(ms, 50)), "p95": float(np.percentile(ms, 95))}


def bench_inbox(work: Path, segments: int, per_segment: int) -> dict[str, float]:
    store = Store.init(work, REGISTRY)
    batches = [
        AppendBatch(stream_id=f"video:w{s % 8}", events=notes(per_segment)) for s in range(segments)
    ]
    start = time.perf_counter()
    for batch in batches:
        write_segment(store.inbox, [batch], REGISTRY)
    written = time.perf_counter() - start
    start = time.perf_counter()
    report = store.ingest_inbox()
    ingested = time.perf_counter() - start
    store.close()
    n = segments * per_segment
    assert report.n_events == n
    return {"write": n / written, "ingest": n / ingested, "n": n}


def bench_rebuild(work: Path, n: int) -> dict[str, float]:
    store = Store.init(work / "rebuild-store", REGISTRY, projectors=projectors())
    for k in range(n // BATCH):
        store.append(f"video:r{k % 50}", notes(BATCH, k * BATCH))
    start = time.perf_counter()
    store.rebuild("notes")
    seconds = time.perf_counter() - start
    rows = store.query("SELECT count(*) AS n FROM notes").to_pylist()[0]["n"]
    store.close()
    assert rows == n
    return {"seconds": seconds, "rate": n / seconds}



def write_section(name: str, text: str) -> None:
    """Replace this bench's section of BENCHMARKS.md, keeping the other benches' sections."""
    path = ROOT / "BENCHMARKS.md"
    old = path.read_text() if path.exists() else "# Benchmarks\n"
    begin, end = f"<!-- begin: {name} -->", f"<!-- end: {name} -->"
    section = f"{begin}\n{text.strip()}\n{end}"
    pattern = re.compile(f"{re.escape(begin)}.*?{re.escape(end)}", re.S)
    new, found = pattern.subn(lambda _: section, old, count=1)
    path.write_text(new if found else f"{old.rstrip()}\n\n{section}\n")


def machine() -> str:
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return (
        f"{cpu_model()}, {os.cpu_count()} cores, {mem:.0f} GiB RAM, {platform.system()} "
        f"{platform.release()}; Python {platform.python_version()}, duckdb "
        f"{duckdb.__version__}, pyarrow {pa.__version__}"
    )


def main() -> None:
    work = Path(tempfile.mkdtemp(prefix="wildlift-bench-"))
    try:
        append0 = bench_append(work / "a0", batches=30, preload=0)
        append1m = bench_append(work / "a1", batches=20, preload=1_000_000)
        prebuilt = bench_prebuilt(work, batches=20)
        latency = bench_latency(work, 500)
        inbox = bench_inbox(work / "i1", segments=100, per_segment=1000)
        inbox10k = bench_inbox(work / "i10", segments=10, per_segment=10_000)
        rebuild = bench_rebuild(work, 1_000_000)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    text = f"""## Event store

Run with `.venv/bin/python benchmarks/store_bench.py` (about three minutes); it rewrites
this section. Machine: {machine()}. Date: {when}.

Appends are batches of 10,000 `NoteAdded` events. The baseline is the least any writer
must do with the same events: serialise the payloads (orjson), build the Arrow table and
`INSERT … SELECT` it into a bare table of the same columns with no constraints, then
COMMIT. Ours adds JSON Schema validation, the idempotency lookup of every event id, the
stream-version check, position assignment and the head/stream bookkeeping. The two run
interleaved batch by batch; figures are medians.

| measure | ours | baseline | ratio (target >= 0.5) |
|---|---|---|---|
| append, empty log | {append0["ours"]:,.0f} events/s | {append0["raw"]:,.0f} events/s | **{append0["ratio"]:.2f}** |
| append, 1,000,000 events already stored | {append1m["ours"]:,.0f} events/s | {append1m["raw"]:,.0f} events/s | **{append1m["ratio"]:.2f}** |

For reference, inserting an already built Arrow table (no serialisation at all) runs at
{prebuilt:,.0f} events/s; against that bare insert our append's ratio is
{append0["ours"] / prebuilt:.2f}.

| measure | result |
|---|---|
| durable single-event append (fsync per commit), 500 appends | p50 {latency["p50"]:.2f} ms, p95 {latency["p95"]:.2f} ms |
| inbox: write 100 segments of 1,000 events | {inbox["write"]:,.0f} events/s |
| inbox: ingest them | {inbox["ingest"]:,.0f} events/s |
| inbox: write 10 segments of 10,000 events | {inbox10k["write"]:,.0f} events/s |
| inbox: ingest them | {inbox10k["ingest"]:,.0f} events/s |
| projection rebuild (`notes`) over 1,000,000 events | {rebuild["seconds"]:.1f} s ({rebuild["rate"]:,.0f} events/s) |

Ingest commits each segment in its own transaction (with its bookkeeping row), so small
segments are bound by the fixed cost of a commit: about ten DuckDB statements (roughly
0.6 ms each in DuckDB 2.0's Python client) and one fsync of the write-ahead log. Batch
workers should write a segment per several thousand events. The single-event latency is
that same fixed cost.
"""
    write_section("store", text)
    print(text)


if __name__ == "__main__":
    main()
