"""verify finds each kind of damage, and passes a healthy store."""

from __future__ import annotations

import numpy as np
import pytest
from support.events import messages

from store import NewEvent


def _faults(store) -> set[str]:
    return {check.name for check in store.verify().faults}


def _blob_event(ref) -> NewEvent:
    return NewEvent(event_type="BlobStored", schema_version=1, payload={"blob": ref.to_json()})


def test_healthy_store_passes(store):
    store.append("chat:a", messages(3))
    store.append("blob:a", [_blob_event(store.artifacts.put_array(np.ones(4)))])
    report = store.verify()
    assert report.ok, report.faults
    assert {c.name for c in report.checks} >= {
        "positions",
        "timestamps",
        "event_ids",
        "streams",
        "append_only",
        "schemas",
        "projections",
        "artifacts",
        "inbox",
    }


def test_corrupt_and_missing_artifacts_are_faults(store):
    kept = store.artifacts.put_array(np.arange(5))
    gone = store.artifacts.put_array(np.arange(6))
    store.append("blob:a", [_blob_event(kept), _blob_event(gone)])
    store.artifacts.path(gone).unlink()
    assert _faults(store) == {"artifacts"}
    store.artifacts.path(kept).write_bytes(b"tampered")
    assert "corrupt" in next(c for c in store.verify().checks if c.name == "artifacts").detail


@pytest.mark.parametrize(
    ("damage", "fault"),
    [
        (
            "INSERT INTO events SELECT global_position + 10, uuid(), stream_id, 99, event_type, "
            "schema_version, payload, actor, recorded_at, NULL, NULL FROM events LIMIT 1",
            {"positions", "streams"},
        ),
        (
            "INSERT INTO events SELECT 4, event_id, 'chat:z', 1, event_type, schema_version, "
            "payload, actor, recorded_at, NULL, NULL FROM events LIMIT 1",
            {"event_ids", "streams", "positions"},
        ),
        (
            "INSERT INTO events SELECT 4, uuid(), 'chat:z', 1, 'MessagePosted', 1, "
            "'{\"txt\": 1}', actor, recorded_at - INTERVAL 1 DAY, NULL, NULL FROM events LIMIT 1",
            {"schemas", "timestamps", "positions", "streams"},
        ),
        ("DROP TRIGGER events_no_delete ON events", {"append_only"}),
    ],
)
def test_damage_written_behind_the_store_is_found(store, damage, fault):
    store.append("chat:a", messages(3))
    with store.recorder.transaction() as con:  # the writer's own connection: DDL is possible
        con.execute(damage)
    assert _faults(store) == fault


@pytest.mark.parametrize("workers", [1, 2])
def test_payloads_are_checked_alike_in_this_process_and_in_workers(store, workers):
    store.append("chat:a", messages(5))
    with store.recorder.transaction() as con:
        con.execute("INSERT INTO events SELECT 6, uuid(), 'chat:a', 6, 'MessagePosted', 1, "
                    "'{\"txt\": 1}', actor, recorded_at, NULL, NULL FROM events LIMIT 1")
        con.execute("INSERT INTO events SELECT 7, uuid(), 'chat:a', 7, 'NoSuchEvent', 1, "
                    "'{}', actor, recorded_at, NULL, NULL FROM events LIMIT 1")
        con.execute("UPDATE meta.log_head SET position = 7")
        con.execute("UPDATE streams SET version = 7, last_position = 7")
    schemas = next(c for c in store.verify(workers=workers).checks if c.name == "schemas")
    assert not schemas.ok
    assert schemas.detail.startswith("2 invalid payloads position 6: MessagePosted v1")
    assert "position 7: unknown event type 'NoSuchEvent'" in schemas.detail
