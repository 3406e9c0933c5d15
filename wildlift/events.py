"""WildLIFT's domain events: frozen, versioned, one JSON Schema per version.

Each class names its ``EVENT_TYPE`` (PascalCase, past tense) and ``SCHEMA_VERSION``;
``schemas/<EVENT_TYPE>/v<SCHEMA_VERSION>.json`` is its contract, checked by the store
on every append. A change of shape adds a version and an upcaster in ``UPCASTERS``.
"""

from __future__ import annotations

import dataclasses
import uuid
from typing import Any, ClassVar, Self

from store import NewEvent, RecordedEvent, uuid7
from wildlift.errors import InputError

EVENT_CLASSES: dict[str, type[DomainEvent]] = {}
"""``{event_type: class}`` of every domain event."""

UPCASTERS: dict[tuple[str, int], Any] = {}
"""``{(event_type, from_version): payload -> payload}``; empty while all types are at v1."""


def video_stream(video_id: str) -> str:
    """The stream of a video's ingest and pipeline outputs."""
    return f"video:{video_id}"


def track_stream(video_id: str, track_id: int) -> str:
    """The stream of human edits of one track (two tracks never conflict)."""
    return f"track:{video_id}:{track_id}"


def register(cls: type[DomainEvent]) -> type[DomainEvent]:
    """Class decorator adding an event type to ``EVENT_CLASSES``."""
    if cls.EVENT_TYPE in EVENT_CLASSES:
        raise TypeError(f"event type {cls.EVENT_TYPE} registered twice")
    EVENT_CLASSES[cls.EVENT_TYPE] = cls
    return cls


@dataclasses.dataclass(frozen=True, kw_only=True)
class DomainEvent:
    """Base of domain events; fields are the payload, ``None`` fields are left out."""

    EVENT_TYPE: ClassVar[str]
    SCHEMA_VERSION: ClassVar[int]

    def payload(self) -> dict[str, Any]:
        # Shallow on purpose: asdict deep-copies and is ten times slower on big batches.
        values = ((f.name, getattr(self, f.name)) for f in dataclasses.fields(self))
        return {name: value for name, value in values if value is not None}

    def to_new_event(
        self,
        *,
        actor: str | None = None,
        correlation_id: str | None = None,
        causation_id: str | None = None,
        event_id: uuid.UUID | None = None,
    ) -> NewEvent:
        return NewEvent(
            event_type=self.EVENT_TYPE,
            schema_version=self.SCHEMA_VERSION,
            payload=self.payload(),
            event_id=event_id or uuid7(),
            actor=actor,
            correlation_id=correlation_id,
            causation_id=causation_id,
        )

    @classmethod
    def from_recorded(cls, event: RecordedEvent) -> Self:
        """The domain event of a stored (and upcast) one."""
        if event.event_type != cls.EVENT_TYPE or event.schema_version != cls.SCHEMA_VERSION:
            raise InputError(
                f"{cls.__name__} cannot read {event.event_type} v{event.schema_version}"
            )
        return cls(**event.payload)


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class NoteAdded(DomainEvent):
    """An annotator's note about a video, a track, or one frame of a track."""

    EVENT_TYPE: ClassVar[str] = "NoteAdded"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    """The video the note is about."""
    text: str
    """The note itself."""
    track_id: int | None = None
    """The track, if the note is about one."""
    frame: int | None = None
    """The frame, if the note is about one."""
