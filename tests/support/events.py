"""Shared pieces of the store tests: the test schemas and event makers."""

from __future__ import annotations

from pathlib import Path

from store import NewEvent, SchemaRegistry

SCHEMA_DIR = Path(__file__).parent / "data" / "schemas"


def upcast_counter_v1(payload: dict) -> dict:
    return {**payload, "unit": "count"}


UPCASTERS = {("CounterIncremented", 1): upcast_counter_v1}


def make_registry() -> SchemaRegistry:
    return SchemaRegistry.from_dir(SCHEMA_DIR, UPCASTERS)


def message(text: str = "hello", **extra: int) -> NewEvent:
    return NewEvent(event_type="MessagePosted", schema_version=1, payload={"text": text, **extra})


def messages(n: int, prefix: str = "m") -> list[NewEvent]:
    return [message(f"{prefix}{i}", seq=i) for i in range(n)]


def counter(by: int, *, version: int = 2, name: str = "c") -> NewEvent:
    payload = {"counter": name, "by": by}
    if version == 2:
        payload["unit"] = "steps"
    return NewEvent(event_type="CounterIncremented", schema_version=version, payload=payload)
