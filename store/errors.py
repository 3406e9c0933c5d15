"""Errors of the event store.

The store imports nothing of WildLIFT, so it has its own family; ``wildlift.errors``
re-exports it so that callers catch one family. Every message is one line that says
what went wrong and, where it helps, what to do.
"""

from __future__ import annotations


class StoreError(Exception):
    """Root of every error the store raises on purpose."""

    def __init__(self, message: str) -> None:
        # One line, always: the CLI prints str(error) as is.
        super().__init__(" ".join(str(message).split()))


class ConcurrencyError(StoreError):
    """A stream was not at the version the writer expected; nothing was written."""

    def __init__(self, stream_id: str, expected: int, actual: int) -> None:
        self.stream_id = stream_id
        self.expected = expected
        self.actual = actual
        super().__init__(
            f"stream {stream_id!r} is at version {actual}, not the expected {expected}; "
            "reload it and retry"
        )


class SchemaError(StoreError):
    """A payload does not match its JSON Schema, or its type/version is unknown."""


class DuplicateEventError(StoreError):
    """An event_id was reused for a different event, or a retried batch was partial."""


class StoreLockedError(StoreError):
    """Another process holds the database for writing (DuckDB allows one)."""

    def __init__(self, path: str, pid: int | None) -> None:
        self.path = path
        self.pid = pid
        holder = f"process {pid}" if pid is not None else "another process"
        super().__init__(f"{path} is held by {holder}")


class AlreadyOpenError(StoreError):
    """This process already has the database open for writing: reuse that store."""


class NotAStoreError(StoreError):
    """A directory is not an event store."""


class StoreFormatError(StoreError):
    """The store was written by a newer program, or its layout is damaged."""


class ArtifactError(StoreError):
    """An artifact is missing, or its bytes do not match its sha256."""


class ReadOnlyQueryError(StoreError):
    """A query would write, or is not a single read statement."""


class QueryError(StoreError):
    """A read query does not parse or fails to run."""


class SegmentError(StoreError):
    """An inbox segment cannot be written or read."""


class SegmentRejectedError(StoreError):
    """The writer set an inbox segment aside instead of committing it (see its reason)."""

    def __init__(self, name: str, reason: str, writer: str = "the writer") -> None:
        self.name = name
        self.reason = reason
        super().__init__(f"{writer} refused it ({reason}); it is kept as inbox/rejected/{name}")
