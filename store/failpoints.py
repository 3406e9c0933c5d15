"""Failpoints: named places where a test may have this process killed outright.

``STORE_FAILPOINTS="append.before-commit@3,artifact.before-publish@1"`` makes the 3rd
append of this process die with SIGKILL just before its COMMIT, and the 1st artifact
write die after its bytes are on disk but before they are published under their hash.
A kill there is the worst a power cut or ``kill -9`` can do at that point; the tests
prove that a rerun recovers. Unset (always, outside those tests) a failpoint costs one
dict lookup.
"""

from __future__ import annotations

import os
import signal
import threading

_counts: dict[str, int] = {}
_lock = threading.Lock()


def _armed() -> dict[str, int]:
    spec = os.environ.get("STORE_FAILPOINTS", "")
    armed = {}
    for item in filter(None, (part.strip() for part in spec.split(","))):
        name, _, nth = item.partition("@")
        armed[name] = int(nth or 1)
    return armed


_ARMED = _armed()


def hit(name: str) -> None:
    """Pass the failpoint ``name``: die here if it is armed for this hit."""
    if name not in _ARMED:
        return
    with _lock:
        _counts[name] = _counts.get(name, 0) + 1
        if _counts[name] == _ARMED[name]:
            os.kill(os.getpid(), signal.SIGKILL)
