"""What only the DuckDB recorder must prove: immutability in the database, migrations, locks."""

from __future__ import annotations

import contextlib

import duckdb
import pytest
from support.events import messages
from support.holder import holding

from store import DuckDBRecorder, StoreError, StoreFormatError, StoreLockedError
from store.duckdb_backend import MIGRATIONS


@pytest.fixture
def duck(tmp_path, registry):
    rec = DuckDBRecorder(tmp_path / "events.duckdb", registry)
    rec.append("chat:a", messages(3))
    yield rec
    rec.close()


@pytest.mark.parametrize(
    "statement",
    [
        "UPDATE events SET actor = 'user:mallory'",
        "UPDATE events SET payload = '{}' WHERE global_position = 1",
        "DELETE FROM events WHERE global_position = 2",
        "DELETE FROM events",
        "TRUNCATE events",
    ],
)
def test_updates_and_deletes_fail_inside_the_database(duck, statement):
    with pytest.raises(duckdb.Error, match="append-only"), duck.transaction() as con:
        con.execute(statement)
    assert [(e.actor, e.payload["text"]) for e in duck.read()] == [
        ("system", "m0"),
        ("system", "m1"),
        ("system", "m2"),
    ]


def test_the_guard_survives_reopening(tmp_path, registry, duck):
    duck.close()
    again = DuckDBRecorder(tmp_path / "events.duckdb", registry)
    try:
        with pytest.raises(duckdb.Error, match="append-only"), again.transaction() as con:
            con.execute("DELETE FROM events")
        assert again.head_position() == 3
        assert again.read()[0].payload == {"text": "m0", "seq": 0}
    finally:
        again.close()


def test_migrations_are_named_and_recorded(duck):
    cur = duck.cursor()
    names = [r[0] for r in cur.execute("SELECT name FROM meta.migrations ORDER BY 1").fetchall()]
    cur.close()
    assert names == [name for name, _ in MIGRATIONS]


def test_a_store_from_a_newer_program_is_refused(tmp_path, registry, duck):
    with duck.transaction() as con:
        con.execute("INSERT INTO meta.migrations VALUES ('9999_future', now())")
    duck.close()
    for read_only in (False, True):
        with pytest.raises(StoreFormatError, match="newer program"):
            DuckDBRecorder(tmp_path / "events.duckdb", registry, read_only=read_only)


def test_read_only_recorder_reads_and_refuses_writes(tmp_path, registry, duck):
    duck.close()
    ro = DuckDBRecorder(tmp_path / "events.duckdb", registry, read_only=True)
    try:
        assert ro.head_position() == 3
        with pytest.raises(StoreError, match="read-only"):
            ro.append("chat:a", messages(1))
    finally:
        ro.close()


def test_one_writer_per_file_in_a_process(tmp_path, registry, duck):
    with pytest.raises(StoreError, match="already open for writing"):
        DuckDBRecorder(tmp_path / "events.duckdb", registry)
    duck.close()
    DuckDBRecorder(tmp_path / "events.duckdb", registry).close()  # free again


def test_a_database_held_by_another_process_is_a_clear_error(tmp_path, registry, duck):
    duck.close()
    setup = f"""
        import duckdb
        con = duckdb.connect({str(tmp_path / "events.duckdb")!r})
    """
    with holding(setup) as holder:
        with pytest.raises(StoreLockedError) as info:
            DuckDBRecorder(tmp_path / "events.duckdb", registry, wait_s=0.2)
        assert info.value.pid == holder.pid
        assert f"process {holder.pid}" in str(info.value)


def test_two_transactions_assigning_positions_conflict_in_the_database(duck):
    """Even bypassing this process's writer lock, DuckDB refuses a second order."""
    first, second = duck.cursor(), duck.cursor()
    try:
        for con in (first, second):
            con.execute("BEGIN TRANSACTION")
        first.execute("UPDATE meta.log_head SET position = position + 1 WHERE id = 1")
        with pytest.raises(duckdb.TransactionException, match="[Cc]onflict"):
            second.execute("UPDATE meta.log_head SET position = position + 1 WHERE id = 1")
            second.execute("COMMIT")
    finally:
        for con in (first, second):
            with contextlib.suppress(duckdb.Error):
                con.execute("ROLLBACK")
            con.close()
    assert duck.head_position() == 3
