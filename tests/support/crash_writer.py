"""Appends batches forever, printing "ack CYCLE BATCH SIZE" after each append returns.

The durability test kills it with SIGKILL at random moments. With THREADS > 1, that many
threads append at once, so their commits are grouped; each ack then also says how many
requests the store's transactions have carried ("ack ... REQUESTS TRANSACTIONS").
Usage: python crash_writer.py STORE CYCLE [THREADS]
"""

from __future__ import annotations

import sys
import threading
from pathlib import Path

from store import AppendBatch, Store
from wildlift import service
from wildlift.events import NoteAdded, track_stream, video_stream

_print_lock = threading.Lock()


def _write(store: Store, cycle: int, first: int, step: int, grouped: bool) -> None:
    batch = first
    while True:
        size = 1 + batch % 7
        notes = [
            NoteAdded(video_id="v1", text=f"c{cycle}-b{batch}-{i}/{size}").to_new_event()
            for i in range(size)
        ]
        if batch % 3 == 0:  # split over two streams: one atomic commit
            store.append_batches(
                [
                    AppendBatch(stream_id=video_stream("v1"), events=notes[: size // 2]),
                    AppendBatch(stream_id=track_stream("v1", 1), events=notes[size // 2 :]),
                ]
            )
        else:
            store.append(video_stream("v1"), notes)
        with _print_lock:
            counts = store.recorder.commit_counts
            extra = f" {counts[1]} {counts[0]}" if grouped else ""
            print(f"ack {cycle} {batch} {size}{extra}", flush=True)
        if not grouped and batch % 10 == 9:
            store.write_snapshot()
        batch += step


def main() -> None:
    store_path, cycle = Path(sys.argv[1]), int(sys.argv[2])
    threads = int(sys.argv[3]) if len(sys.argv) > 3 else 1
    store = service.open_store(store_path, wait_s=10)
    print("ready", flush=True)
    if threads == 1:
        _write(store, cycle, 0, 1, grouped=False)
    workers = [threading.Thread(target=_write, args=(store, cycle, t, threads, True),
                                daemon=True) for t in range(threads)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()


if __name__ == "__main__":
    main()
