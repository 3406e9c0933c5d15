"""views/ snapshots: what readers see while another process holds the database."""

from __future__ import annotations

import json
import os
import time

import pytest
from support.events import counter, messages
from support.holder import holding

from store import Projector, Store, StoreLockedError
from store.snapshot import SUPERSEDED_GRACE_S, Manifest, SnapshotReader


def test_snapshot_has_the_log_streams_and_its_age(store, registry):
    store.append("chat:a", messages(3))
    manifest = store.write_snapshot()
    assert manifest.position == 3 and len(manifest.log_parts) == 1
    store.append("chat:b", messages(2))
    manifest = store.write_snapshot()
    assert len(manifest.log_parts) == 2  # a new part for the new rows only
    reader = SnapshotReader(store.views, registry)
    try:
        assert reader.head_position() == 5
        assert [e.global_position for e in reader.read()] == [1, 2, 3, 4, 5]
        assert reader.stream_version("chat:b") == 2
        assert reader.age.total_seconds() < 60
        cur = reader.cursor()
        assert cur.execute("SELECT count(*) FROM events").fetchall() == [(5,)]
        cur.close()
    finally:
        reader.close()


def test_many_refreshes_are_compacted(store):
    for i in range(40):
        store.append("chat:a", messages(1, f"{i}-"))
        manifest = store.write_snapshot()
    assert len(manifest.log_parts) <= 33
    files = set((store.views / "log").glob("*.parquet"))
    listed = {store.views / p for p in manifest.log_parts}
    assert listed <= files  # superseded parts stay a while for readers still using them
    aged = files - listed
    assert aged  # compaction superseded parts
    old = time.time() - SUPERSEDED_GRACE_S - 1
    for path in aged:
        os.utime(path, (old, old))
    store.append("chat:a", messages(1, "last-"))
    manifest = store.write_snapshot()
    remaining = set((store.views / "log").glob("*.parquet"))
    assert not aged & remaining  # gone once past the grace period
    assert {store.views / p for p in manifest.log_parts} <= remaining


def test_a_reader_keeps_its_files_while_the_writer_refreshes(store, registry):
    store.append("chat:a", messages(2))
    store.write_snapshot()
    reader = SnapshotReader(store.views, registry)
    try:
        for i in range(3):
            store.append("chat:a", messages(1, f"{i}-"))
            store.write_snapshot()  # new table files, new manifest
        cur = reader.cursor()
        assert cur.execute("SELECT count(*) FROM streams").fetchall() == [(1,)]
        assert cur.execute("SELECT count(*) FROM events").fetchall() == [(2,)]
        cur.close()
    finally:
        reader.close()


def test_upcasting_applies_to_snapshot_reads(store, registry):
    store.append("count:a", [counter(4, version=1)])
    store.write_snapshot()
    reader = SnapshotReader(store.views, registry)
    try:
        assert reader.read()[0].payload == {"counter": "c", "by": 4, "unit": "count"}
    finally:
        reader.close()


def test_readers_fall_back_to_the_snapshot_while_another_process_writes(store_dir, registry):
    with Store.init(store_dir, registry) as store:
        store.append("chat:a", messages(2))
    setup = f"""
        from support.events import make_registry, messages
        from store import Store
        store = Store.open({str(store_dir)!r}, make_registry())
        store.append("chat:a", messages(1, "held"))
        store.write_snapshot()
    """
    with holding(setup, "store.close()"):
        with pytest.raises(StoreLockedError):
            Store.open(store_dir, registry, read_only=True)
        with Store.open(store_dir, registry, read_only=True, snapshot_fallback=True) as reader:
            assert reader.snapshot_age is not None
            assert [e.payload["text"] for e in reader.read()] == ["m0", "m1", "held0"]
            assert reader.query("SELECT count(*) AS n FROM events").to_pylist() == [{"n": 3}]
            assert reader.stats()["snapshot_age_s"] >= 0
    manifest = json.loads((store_dir / "views" / "manifest.json").read_text())
    assert Manifest.load(store_dir / "views").position == manifest["position"] == 3


class _Count(Projector):
    """Counts one event type into a table of its own."""

    version = 1

    def __init__(self, name: str, event_type: str) -> None:
        self.name, self.tables, self.event_types = name, (f"{name}_n",), (event_type,)

    def create(self, con):
        con.execute(f"CREATE TABLE {self.tables[0]} (n BIGINT)")
        con.execute(f"INSERT INTO {self.tables[0]} VALUES (0)")

    def apply(self, con, events):
        con.execute(f"UPDATE {self.tables[0]} SET n = n + ?", [events.num_rows])


def _two_counts(store_dir, registry, *, init: bool = False) -> Store:
    projectors = [_Count("messages", "MessagePosted"), _Count("counters", "CounterIncremented")]
    opener = Store.init if init else Store.open
    return opener(store_dir, registry, projectors=projectors)


def test_a_refresh_rewrites_only_the_tables_that_changed(store_dir, registry):
    with _two_counts(store_dir, registry, init=True) as store:
        store.append("chat:a", messages(2))
        store.append("count:c", [counter(1)])
        first = store.write_snapshot()
        store.append("chat:a", messages(1, "more"))
        second = store.write_snapshot()
        assert second.tables["counters_n"] == first.tables["counters_n"]  # kept
        assert second.tables["messages_n"] != first.tables["messages_n"]
        assert second.tables["streams"] != first.tables["streams"]
        third = store.write_snapshot()  # nothing new: nothing rewritten
        assert third.tables == second.tables and third.log_parts == second.log_parts
    assert _snapshot_rows(store_dir, registry, "SELECT n FROM messages_n") == [(3,)]
    assert _snapshot_rows(store_dir, registry, "SELECT n FROM counters_n") == [(1,)]


def test_opening_and_closing_a_store_at_its_snapshot_writes_nothing(store_dir, registry):
    with _two_counts(store_dir, registry, init=True) as store:
        store.append("chat:a", messages(2))
    written = Manifest.load(store_dir / "views")
    _two_counts(store_dir, registry).close()
    assert Manifest.load(store_dir / "views") == written
    with _two_counts(store_dir, registry) as store:  # an append after reopening
        store.append("count:c", [counter(4)])
    after = Manifest.load(store_dir / "views")
    assert after.tables["messages_n"] == written.tables["messages_n"]
    assert after.tables["counters_n"] != written.tables["counters_n"]


def test_a_snapshot_behind_the_log_is_rewritten_whole(store_dir, registry):
    with _two_counts(store_dir, registry, init=True) as store:
        store.append("chat:a", messages(2))
    written = Manifest.load(store_dir / "views")
    store = _two_counts(store_dir, registry)
    store.append("chat:a", messages(1, "lost-"))
    store.recorder.close()  # as if killed before its snapshot: the views lag the log
    with _two_counts(store_dir, registry) as store:
        pass
    after = Manifest.load(store_dir / "views")
    assert after.position == 3
    assert all(after.tables[t] != written.tables[t] for t in written.tables)


class _PerRoom(Projector):
    """Counts messages per stream (a room), its table split by room."""

    name, tables, event_types, partition_key = "rooms", ("per_room",), ("MessagePosted",), "room"

    def create(self, con):
        con.execute("CREATE TABLE per_room (room VARCHAR, n BIGINT)")

    def apply(self, con, events):
        for room in events.column("stream_id").to_pylist():
            if con.execute("UPDATE per_room SET n = n + 1 WHERE room = ? RETURNING n",
                           [room]).fetchall() == []:
                con.execute("INSERT INTO per_room VALUES (?, 1)", [room])

    def partitions(self, events):
        return set(events.column("stream_id").to_pylist())


def _snapshot_rows(store_dir, registry, sql):
    """``sql``'s rows as a reader in another process gets them, from the snapshot."""
    reader = SnapshotReader(store_dir / "views", registry)
    try:
        cur = reader.cursor()
        rows = cur.execute(sql).fetchall()
        cur.close()
        return rows
    finally:
        reader.close()


def _rooms(store_dir, registry):
    return _snapshot_rows(store_dir, registry, "SELECT room, n FROM per_room ORDER BY room")


def test_a_split_table_rewrites_only_the_parts_that_changed(store_dir, registry):
    with Store.init(store_dir, registry, projectors=[_PerRoom()]) as store:
        empty = store.write_snapshot().tables["per_room"]
        assert empty.key == "room" and list(empty.parts) == [""]  # its columns, no rows
        store.append("chat:a", messages(2))
        store.append("chat:b", messages(1, "b"))
        first = store.write_snapshot().tables["per_room"]
        assert sorted(first.parts) == ["chat:a", "chat:b"]
        store.append("chat:a", messages(1, "more"))
        second = store.write_snapshot().tables["per_room"]
        assert second.parts["chat:b"] == first.parts["chat:b"]  # kept
        assert second.parts["chat:a"] != first.parts["chat:a"]
        assert _rooms(store_dir, registry) == [("chat:a", 3), ("chat:b", 1)]
        store.rebuild("rooms")  # a rebuild counts as a change of every part
        third = store.write_snapshot().tables["per_room"]
        assert not set(third.parts.values()) & set(second.parts.values())
    assert _rooms(store_dir, registry) == [("chat:a", 3), ("chat:b", 1)]


def test_a_snapshot_of_the_first_format_still_reads(store_dir, registry):
    with _two_counts(store_dir, registry, init=True) as store:
        store.append("chat:a", messages(2))
    path = store_dir / "views" / "manifest.json"
    data = json.loads(path.read_text())
    data["format"] = "event-store-snapshot/1"
    data["tables"] = {t: entry["parts"][""] for t, entry in data["tables"].items()}
    path.write_text(json.dumps(data))
    assert Manifest.load(store_dir / "views").tables["messages_n"].key is None
    assert _snapshot_rows(store_dir, registry, "SELECT n FROM messages_n") == [(2,)]


def test_a_projection_rebuilt_at_open_refreshes_the_snapshot_at_close(store_dir, registry):
    with _two_counts(store_dir, registry, init=True) as store:
        store.append("chat:a", messages(2))
    written = Manifest.load(store_dir / "views")

    class Recounted(_Count):
        version = 2  # a new version: rebuilt at open, with no new event

    projectors = [Recounted("messages", "MessagePosted"), _Count("counters",
                                                                 "CounterIncremented")]
    Store.open(store_dir, registry, projectors=projectors).close()
    after = Manifest.load(store_dir / "views")
    assert after.position == written.position
    assert after.tables["messages_n"] != written.tables["messages_n"]
    assert after.tables["counters_n"] == written.tables["counters_n"]
