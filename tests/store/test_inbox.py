"""Inbox segments: other processes append, the writer ingests each exactly once."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from support.events import message, messages
from support.reliability import record

from store import AppendBatch, SegmentError, write_segment
from store.inbox import pending_segments, read_segment

WORKER = Path(__file__).parents[1] / "support" / "inbox_worker.py"


def test_segment_is_ingested_once_and_removed(store, registry):
    batch = AppendBatch(stream_id="chat:a", events=messages(3), expected_version=0)
    path = write_segment(store.inbox, [batch], registry)
    assert path.name.startswith("seg-") and path.exists()
    assert not list(store.inbox.glob(".tmp-*"))
    report = store.ingest_inbox()
    assert report.ingested == [(path.name, 3)] and report.n_events == 3
    assert not path.exists()
    assert [e.payload["text"] for e in store.read()] == ["m0", "m1", "m2"]
    assert store.ingest_inbox().ingested == []
    booked = store.query(
        "SELECT name, n_events, first_position, last_position FROM meta.ingested_segments"
    ).to_pylist()
    assert booked == [{"name": path.name, "n_events": 3, "first_position": 1, "last_position": 3}]


def test_a_segment_seen_again_after_commit_is_skipped(store, registry, tmp_path):
    """A crash between the commit and the file's removal must not ingest it twice."""
    path = write_segment(
        store.inbox, [AppendBatch(stream_id="chat:a", events=messages(2))], registry
    )
    keep = tmp_path / "copy.parquet"
    shutil.copy(path, keep)
    store.ingest_inbox()
    shutil.copy(keep, path)  # as if the process died before unlinking it
    report = store.ingest_inbox()
    assert report.skipped == [path.name] and report.ingested == []
    assert store.head_position() == 2 and not path.exists()


def test_the_background_pass_and_a_caller_ingest_side_by_side(store, registry):
    """The annotation server's background thread ingests beside its poll: two passes at
    once must neither unlink a segment twice nor commit one twice."""
    errors: list[BaseException] = []

    def ingest() -> None:
        try:
            for _ in range(20):
                store.ingest_inbox()
        except BaseException as error:  # noqa: BLE001 -- reported by the assert below
            errors.append(error)

    for round_ in range(5):
        for i in range(8):
            batch = AppendBatch(stream_id=f"chat:{round_}-{i}", events=messages(1))
            write_segment(store.inbox, [batch], registry)
        threads = [threading.Thread(target=ingest) for _ in range(3)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    assert errors == []
    assert store.head_position() == 40 and not pending_segments(store.inbox)


def test_segments_keep_their_writers_order(store, registry):
    for start in range(0, 30, 5):
        batch = AppendBatch(
            stream_id="chat:a",
            expected_version=start,
            events=[message("x", seq=i) for i in range(start, start + 5)],
        )
        write_segment(store.inbox, [batch], registry)
    assert len(store.ingest_inbox().ingested) == 6
    assert [e.payload["seq"] for e in store.read()] == list(range(30))


def test_conflicting_segment_is_set_aside_with_its_reason(store, registry):
    store.append("chat:a", messages(2))
    stale = write_segment(
        store.inbox,
        [
            AppendBatch(stream_id="chat:b", events=messages(1, "b")),
            AppendBatch(stream_id="chat:a", events=messages(1, "late"), expected_version=0),
        ],
        registry,
    )
    fine = write_segment(
        store.inbox, [AppendBatch(stream_id="chat:c", events=messages(1))], registry
    )
    report = store.ingest_inbox()
    assert [name for name, _ in report.rejected] == [stale.name]
    assert "expected 0" in report.rejected[0][1]
    assert [name for name, _ in report.ingested] == [fine.name]
    rejected = store.inbox / "rejected" / stale.name
    assert rejected.exists()
    assert "expected 0" in (store.inbox / "rejected" / f"{stale.name}.reason").read_text()
    # Nothing of the rejected segment was committed, not even its first batch.
    assert store.stream_version("chat:b") == 0
    assert read_segment(rejected, registry).batches[1].expected_version == 0  # kept whole
    assert store.stats()["inbox_rejected"] == 1


@pytest.mark.parametrize("damage", ["garbage", "truncated", "foreign"])
def test_corrupt_segment_is_set_aside(store, registry, damage):
    good = write_segment(
        store.inbox, [AppendBatch(stream_id="chat:a", events=messages(1))], registry
    )
    bad = store.inbox / "seg-00000000000000000000-1-deadbeef.parquet"
    if damage == "garbage":
        bad.write_bytes(b"\x00\xffnot parquet at all")
    elif damage == "truncated":
        bad.write_bytes(good.read_bytes()[:40])
    else:
        import pyarrow as pa
        import pyarrow.parquet as pq

        pq.write_table(pa.table({"x": [1]}), bad)
    with pytest.raises(SegmentError):
        read_segment(bad, registry)
    report = store.ingest_inbox()
    assert [name for name, _ in report.rejected] == [bad.name]
    assert [name for name, _ in report.ingested] == [good.name]
    assert (store.inbox / "rejected" / bad.name).exists()


def test_invalid_events_never_reach_the_inbox(store, registry):
    from store import NewEvent, SchemaError

    bad = NewEvent(event_type="MessagePosted", schema_version=1, payload={"text": 1})
    with pytest.raises(SchemaError):
        write_segment(store.inbox, [AppendBatch(stream_id="chat:a", events=[bad])], registry)
    assert pending_segments(store.inbox) == []
    assert not list(store.inbox.glob(".tmp-*"))


@pytest.mark.slow
def test_eight_processes_write_concurrently_and_all_events_land_once(store):
    n_writers, n_events, per_segment = 8, 500, 25
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    began = time.perf_counter()
    workers = [
        subprocess.Popen(
            [
                sys.executable,
                str(WORKER),
                str(store.inbox),
                str(w),
                str(n_events),
                str(per_segment),
            ],
            env=env,
        )
        for w in range(n_writers)
    ]
    stop = threading.Event()
    passes = []

    def ingest_while_they_write() -> None:
        while not stop.is_set():
            passes.append(store.ingest_inbox())

    ingester = threading.Thread(target=ingest_while_they_write)
    ingester.start()
    for worker in workers:
        assert worker.wait(timeout=120) == 0
    stop.set()
    ingester.join()
    passes.append(store.ingest_inbox())
    assert not any(p.rejected for p in passes)
    assert sum(len(p.ingested) for p in passes) == n_writers * n_events // per_segment
    assert pending_segments(store.inbox) == []

    events = store.read()
    assert len(events) == n_writers * n_events
    assert len({e.event_id for e in events}) == len(events)
    for w in range(n_writers):
        mine = [e for e in events if e.stream_id == f"worker:w{w}"]
        assert [e.payload["seq"] for e in mine] == list(range(n_events))
        assert [e.stream_version for e in mine] == list(range(1, n_events + 1))
    assert store.verify().ok
    record("load", "8 processes writing through the inbox while the writer ingests",
           writers=n_writers, events=len(events), segments=n_writers * n_events // per_segment,
           lost=0, duplicates=0, seconds=round(time.perf_counter() - began, 1))
