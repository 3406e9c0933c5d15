"""Atomic, durable file writes: temp file in the same folder, fsync, then publish."""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from store import failpoints


def fsync_dir(path: Path) -> None:
    """Make a rename or link inside ``path`` survive power loss."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_writer(final: Path, *, exclusive: bool = False) -> Iterator[BinaryIO]:
    """Write ``final`` so that readers see all of it or nothing.

    With ``exclusive`` the file is published with ``link`` (fails with
    ``FileExistsError`` if the name exists: put-if-absent); otherwise ``replace``.
    """
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".tmp-{uuid.uuid4().hex}-{final.name}"
    try:
        with open(tmp, "wb") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        failpoints.hit("atomic-write.before-publish")
        if exclusive:
            os.link(tmp, final)
            os.unlink(tmp)
        else:
            os.replace(tmp, final)
        fsync_dir(final.parent)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
