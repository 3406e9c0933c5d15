"""Appends batches forever, printing "ack CYCLE BATCH SIZE" after each append returns.

The durability test kills it with SIGKILL at random moments.
Usage: python crash_writer.py STORE CYCLE
"""

from __future__ import annotations

import sys
from pathlib import Path

from store import AppendBatch
from wildlift import service
from wildlift.events import NoteAdded, track_stream, video_stream


def main() -> None:
    store_path, cycle = Path(sys.argv[1]), int(sys.argv[2])
    store = service.open_store(store_path, wait_s=10)
    print("ready", flush=True)
    batch = 0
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
        print(f"ack {cycle} {batch} {size}", flush=True)
        if batch % 10 == 9:
            store.write_snapshot()
        batch += 1


if __name__ == "__main__":
    main()
