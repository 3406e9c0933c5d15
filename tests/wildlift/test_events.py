"""Domain events and their JSON Schemas stay in step."""

from __future__ import annotations

import dataclasses
import json

import pytest

from store import MemoryRecorder
from wildlift.events import EVENT_CLASSES, NoteAdded, track_stream, video_stream
from wildlift.registry import schema_dir, schema_registry

EXAMPLES = {"NoteAdded": NoteAdded(video_id="v1", text="left flank scar", track_id=3, frame=40)}


def test_every_event_class_has_its_schema_and_every_schema_a_class():
    on_disk = {(p.parent.name, int(p.stem[1:])) for p in schema_dir().glob("*/v*.json")}
    latest = {(name, cls.SCHEMA_VERSION) for name, cls in EVENT_CLASSES.items()}
    assert latest <= on_disk
    assert {name for name, _ in on_disk} == set(EVENT_CLASSES)
    assert set(EXAMPLES) == set(EVENT_CLASSES)  # a new event type needs an example here


@pytest.mark.parametrize("name", sorted(EVENT_CLASSES))
def test_events_are_frozen_and_round_trip_through_the_store(name):
    event = EXAMPLES[name]
    with pytest.raises(dataclasses.FrozenInstanceError):
        event.video_id = "other"  # type: ignore[misc]
    recorder = MemoryRecorder(schema_registry())
    recorder.append(video_stream("v1"), [event.to_new_event(actor="user:ana")])
    stored = recorder.read()[0]
    assert stored.actor == "user:ana"
    assert type(event).from_recorded(stored) == event


def test_schema_files_are_strict_documents():
    for path in schema_dir().glob("*/v*.json"):
        schema = json.loads(path.read_text())
        assert schema["$schema"].endswith("2020-12/schema"), path
        assert schema["additionalProperties"] is False, path
        assert schema["title"].startswith(path.parent.name), path


def test_stream_names():
    assert video_stream("v1") == "video:v1"
    assert track_stream("v1", 7) == "track:v1:7"
    with pytest.raises(Exception, match="stream id"):
        MemoryRecorder(schema_registry()).append("video:bad id", [])
