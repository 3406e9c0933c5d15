"""WildLIFT's errors. The store's family is re-exported so callers catch one family.

Every message is one line naming what went wrong and where (file and line, frame,
track), which is what the CLI prints.
"""

from __future__ import annotations

from collections.abc import Sequence

from store.errors import ArtifactError as ArtifactError
from store.errors import ConcurrencyError as ConcurrencyError
from store.errors import DuplicateEventError as DuplicateEventError
from store.errors import NotAStoreError as NotAStoreError
from store.errors import QueryError as QueryError
from store.errors import ReadOnlyQueryError as ReadOnlyQueryError
from store.errors import SchemaError as SchemaError
from store.errors import SegmentError as SegmentError
from store.errors import SegmentRejectedError as SegmentRejectedError
from store.errors import StoreError as StoreError
from store.errors import StoreFormatError as StoreFormatError
from store.errors import StoreLockedError as StoreLockedError


class WildliftError(Exception):
    """Root of every error WildLIFT raises on purpose."""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))


class InputError(WildliftError):
    """A file, argument or value given to WildLIFT is unusable."""


class TelemetryError(InputError):
    """Telemetry (SRT, flight log) cannot be parsed or matched to frames."""


class BackendError(WildliftError):
    """A reconstruction or segmentation backend failed or is misconfigured."""


class ExportError(WildliftError):
    """An export cannot be written as asked."""


USER_ERRORS: tuple[type[Exception], ...] = (WildliftError, StoreError)
"""What the CLI reports as one line and a non-zero exit instead of a traceback."""


def shown(value: object, width: int = 40) -> str:
    """``repr(value)`` cut to ``width`` characters, for quoting bad input in a message
    that must stay one short line."""
    try:
        text = repr(value)
    except ValueError:  # an int of over 4300 digits has no repr
        text = f"<a {type(value).__name__} too large to show>"
    return text if len(text) <= width else text[: width - 1] + "…"


def number_ranges(numbers: Sequence[int], most: int = 6) -> str:
    """``0-93, 95, 97-99`` for ascending numbers (frames, tracks), cut after ``most`` runs,
    so that a message can name what it is about and stay one line."""
    runs: list[list[int]] = []
    for f in numbers:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    shown_runs = [f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:most]]
    more = len(runs) - most
    return ", ".join(shown_runs) + (f" and {more} more run{'s' * (more > 1)}" if more > 0
                                    else "")
