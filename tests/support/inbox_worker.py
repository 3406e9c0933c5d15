"""A batch worker in its own process: writes its events as inbox segments.

Usage: python inbox_worker.py INBOX WRITER N_EVENTS PER_SEGMENT
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from store import AppendBatch, write_segment  # noqa: E402
from support.events import make_registry, message  # noqa: E402


def main() -> None:
    inbox, writer, n_events, per_segment = sys.argv[1], *map(int, sys.argv[2:5])
    registry = make_registry()
    stream = f"worker:w{writer}"
    for start in range(0, n_events, per_segment):
        events = [
            message(f"w{writer}", seq=seq, writer=writer)
            for seq in range(start, min(start + per_segment, n_events))
        ]
        batch = AppendBatch(stream_id=stream, events=events, expected_version=start)
        write_segment(Path(inbox), [batch], registry)


if __name__ == "__main__":
    main()
