"""The envelope: what a writer hands the store, and what a reader gets back."""

from __future__ import annotations

import dataclasses
import datetime as dt
import re
import uuid
from collections.abc import Mapping, Sequence
from typing import Any

import pyarrow as pa

from store.ids import uuid7

EVENT_TYPE_RE = re.compile(r"^[A-Z][A-Za-z0-9]*$")
"""Event types are PascalCase, past tense by convention (``NoteAdded``)."""

STREAM_ID_RE = re.compile(r"^[a-z][a-z0-9_-]*(:[A-Za-z0-9][A-Za-z0-9_.-]*)+$")
"""Stream ids are ``<kind>:<key>[:<key>...]``, e.g. ``video:v1`` or ``track:v1:3``; keys
are file-name safe because exports partition folders by them."""

LOG_SCHEMA = pa.schema(
    [
        ("global_position", pa.int64()),
        ("event_id", pa.string()),
        ("stream_id", pa.string()),
        ("stream_version", pa.int64()),
        ("event_type", pa.string()),
        ("schema_version", pa.int32()),
        ("payload", pa.string()),
        ("actor", pa.string()),
        ("recorded_at", pa.timestamp("us", tz="UTC")),
        ("correlation_id", pa.string()),
        ("causation_id", pa.string()),
    ]
)
"""Arrow schema of the log as readers see it (event ids as text, payloads as JSON text)."""


def check_stream_id(stream_id: str) -> str:
    """Return ``stream_id`` if it is well formed, else raise ``ValueError``."""
    if not isinstance(stream_id, str) or not STREAM_ID_RE.match(stream_id):
        raise ValueError(
            f"stream id must look like 'kind:key' (e.g. 'video:v1'), got {stream_id!r}"
        )
    return stream_id


@dataclasses.dataclass(frozen=True, kw_only=True, slots=True)
class NewEvent:
    """An event a writer wants appended."""

    event_type: str
    """PascalCase type; selects the JSON Schema ``schemas/<event_type>/v<N>.json``."""
    schema_version: int
    """Version of the payload's schema, >= 1."""
    payload: Mapping[str, Any]
    """JSON-serialisable mapping, validated against its schema on append."""
    event_id: uuid.UUID = dataclasses.field(default_factory=uuid7)
    """Client-made id; appending the same event again is a no-op."""
    actor: str | None = None
    """``pipeline:<stage>@<version>`` or ``user:<name>``; the store's default if None."""
    correlation_id: str | None = None
    """The run this event belongs to."""
    causation_id: str | None = None
    """The event (id) that caused this one, if any."""

    def __post_init__(self) -> None:
        if not isinstance(self.event_type, str) or not EVENT_TYPE_RE.match(self.event_type):
            raise ValueError(f"event_type must be PascalCase, got {self.event_type!r}")
        if (
            not isinstance(self.schema_version, int)
            or isinstance(self.schema_version, bool)
            or self.schema_version < 1
        ):
            raise ValueError(f"schema_version must be an int >= 1, got {self.schema_version!r}")
        if not isinstance(self.payload, Mapping):
            raise ValueError(f"payload must be a mapping, got {type(self.payload).__name__}")
        if not isinstance(self.event_id, uuid.UUID):
            raise ValueError(f"event_id must be a uuid.UUID, got {type(self.event_id).__name__}")


@dataclasses.dataclass(frozen=True, kw_only=True, slots=True)
class RecordedEvent:
    """An event as stored: the envelope of docs/architecture.md §2.2."""

    global_position: int
    """Position in the whole log, 1-based, strictly increasing in commit order."""
    event_id: uuid.UUID
    stream_id: str
    stream_version: int
    """Position within its stream, 1-based and contiguous."""
    event_type: str
    schema_version: int
    """The payload's version; after upcasting on read, the latest known."""
    payload: dict[str, Any]
    actor: str
    recorded_at: dt.datetime
    """UTC commit time; never decreases along the log."""
    correlation_id: str | None
    causation_id: str | None


@dataclasses.dataclass(frozen=True, kw_only=True, slots=True)
class AppendBatch:
    """Events for one stream, appended atomically with an optional version check."""

    stream_id: str
    events: Sequence[NewEvent]
    expected_version: int | None = None
    """The stream's version the writer saw (0 = no events yet); None skips the check."""

    def __post_init__(self) -> None:
        check_stream_id(self.stream_id)
        if self.expected_version is not None and (
            not isinstance(self.expected_version, int) or self.expected_version < 0
        ):
            raise ValueError(
                f"expected_version must be None or an int >= 0, got {self.expected_version!r}"
            )
        for event in self.events:
            if not isinstance(event, NewEvent):
                raise ValueError(f"events must be NewEvent, got {type(event).__name__}")


@dataclasses.dataclass(frozen=True, kw_only=True, slots=True)
class AppendResult:
    """What one batch's append did."""

    stream_id: str
    stream_version: int
    """The stream's version after the append."""
    first_position: int
    """Global position of the batch's first event (0 for an empty batch)."""
    last_position: int
    n_events: int
    duplicate: bool = False
    """True when every event was already stored: the append was a no-op."""
