"""Edits boxes through a held store, as the annotation server does, printing "ack SEQ"
after each edit returns (the moment the server would tell the browser it is saved).

The fault test kills it with SIGKILL mid-edit. Each edit moves the box of a track at a
frame to x = SEQ, so the log shows which acknowledged edits survived.
Usage: python crash_editor.py STORE VIDEO_ID FIRST_SEQ TRACK:FRAME [TRACK:FRAME ...]
"""

from __future__ import annotations

import sys
from pathlib import Path

from wildlift.annotate import service as annotate
from wildlift.session import Session


def main() -> None:
    store_path, video_id, seq = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    targets = [tuple(map(int, t.split(":"))) for t in sys.argv[4:]]
    with Session.hold(store_path) as held:
        print("ready", flush=True)
        while True:
            track, frame = targets[seq % len(targets)]
            annotate.set_box(held, video_id, track, frame, center=[float(seq), 0.0, 0.0])
            print(f"ack {seq}", flush=True)
            seq += 1


if __name__ == "__main__":
    main()
