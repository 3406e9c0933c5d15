"""Appends ever larger notes under a file-size limit, as a disk filling up would.

Prints "ack N" after each append returns and, when an append fails, "refused
<ErrorType>: <message>" and the store's head, then exits 0. The file-size limit
(RLIMIT_FSIZE) stands in for a full disk: writes past it fail with EFBIG, the way they
fail with ENOSPC on a full one, and SIGXFSZ is ignored so the write returns an error
instead of killing the process.
Usage: python disk_filler.py STORE LIMIT_BYTES
"""

from __future__ import annotations

import resource
import signal
import sys
from pathlib import Path

from wildlift import service
from wildlift.errors import USER_ERRORS
from wildlift.events import NoteAdded, video_stream


def main() -> None:
    store_path, limit = Path(sys.argv[1]), int(sys.argv[2])
    store = service.open_store(store_path, wait_s=10)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    n = 0
    try:
        while True:
            text = f"note {n} " + "x" * 9_000
            store.append(video_stream("v1"), [NoteAdded(video_id="v1", text=text
                                                        ).to_new_event()])
            print(f"ack {n}", flush=True)
            n += 1
    except USER_ERRORS as error:
        print(f"refused {type(error).__name__}: {error}", flush=True)
    print(f"head {store.head_position()}", flush=True)


if __name__ == "__main__":
    main()
