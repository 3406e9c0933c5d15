"""`KnownIds`: never misses a stored id, rarely names a new one."""

from __future__ import annotations

import uuid

import duckdb
from hypothesis import given, settings
from hypothesis import strategies as st
from support.events import messages

from store import DuckDBRecorder
from store.idfilter import KnownIds

ids = st.lists(st.integers(0, 2**128 - 1), max_size=200, unique=True)


def _log(stored: list[int]) -> duckdb.DuckDBPyConnection:
    con = duckdb.connect()
    con.execute("CREATE TABLE events (event_id UUID)")
    if stored:
        con.execute("INSERT INTO events SELECT unnest(?::UUID[])",
                    [[str(uuid.UUID(int=i)) for i in stored]])
    return con


@settings(max_examples=50, deadline=None)
@given(stored=ids, added=ids, new=ids)
def test_every_stored_or_added_id_is_a_candidate(stored, added, new):
    known = KnownIds(_log(stored))
    known.add(added)
    assert set(known.candidates(stored + added)) == set(stored + added)
    # A new id is a candidate only if its high 64 bits collide with a known id's.
    high = {i >> 64 for i in stored + added}
    assert set(known.candidates(new)) == {i for i in new if i >> 64 in high}


def test_the_recent_ids_merge_into_the_sorted_ones():
    known = KnownIds(_log([]))
    many = [uuid.uuid4().int for _ in range(120_000)]
    known.add(many)  # past the merge threshold
    assert set(known.candidates(many[:1000])) == set(many[:1000])
    assert known.candidates([uuid.uuid4().int for _ in range(1000)]) == []


def test_a_long_log_builds_the_filter_and_keeps_retries_idempotent(tmp_path, registry,
                                                                   monkeypatch):
    monkeypatch.setattr("store.duckdb_backend.BUILD_FROM", 300)
    rec = DuckDBRecorder(tmp_path / "events.duckdb", registry)
    try:
        first = rec.append("chat:a", messages(300))
        assert rec._known is None  # the log was empty: scanned
        batch = messages(400, "b")
        stored = rec.append("chat:b", batch)
        assert rec._known is not None
        again = rec.append("chat:b", batch)  # a retry, found through the filter
        assert again.duplicate and again.first_position == stored.first_position
        assert rec.append("chat:a", messages(300), expected_version=300).first_position == 701
        assert first.last_position == 300 and rec.head_position() == 1000
    finally:
        rec.close()
