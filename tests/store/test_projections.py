"""Projections: incremental updates equal a rebuild; versions trigger rebuilds; as-of."""

from __future__ import annotations

import random

import duckdb
import pyarrow as pa
import pytest
from support.events import counter, messages

from store import Projector, Store, registered


class Totals(Projector):
    """Sum of increments per counter, and the count of messages."""

    name = "totals"
    version = 1
    tables = ("totals", "message_count")
    event_types = ("CounterIncremented", "MessagePosted")

    def create(self, con: duckdb.DuckDBPyConnection) -> None:
        con.execute(
            "CREATE TABLE totals (counter VARCHAR PRIMARY KEY, total BIGINT, unit VARCHAR, "
            "last_position BIGINT)"
        )
        con.execute("CREATE TABLE message_count (n BIGINT)")
        con.execute("INSERT INTO message_count VALUES (0)")

    def apply(self, con: duckdb.DuckDBPyConnection, events: pa.Table) -> None:
        with registered(con, "_batch", events):
            con.execute("""
                INSERT INTO totals
                SELECT payload::JSON->>'counter', sum((payload::JSON->>'by')::BIGINT),
                       last(payload::JSON->>'unit' ORDER BY global_position),
                       max(global_position)
                FROM _batch WHERE event_type = 'CounterIncremented' GROUP BY 1
                ON CONFLICT (counter) DO UPDATE SET total = total + excluded.total,
                    unit = excluded.unit, last_position = excluded.last_position""")
            con.execute(
                "UPDATE message_count SET n = n + (SELECT count(*) FROM _batch "
                "WHERE event_type = 'MessagePosted')"
            )


class Exploding(Totals):
    name = "exploding"
    tables = ("exploding_totals",)

    def create(self, con):
        con.execute("CREATE TABLE exploding_totals (n BIGINT)")

    def apply(self, con, events):
        con.execute("INSERT INTO exploding_totals VALUES (1)")
        raise RuntimeError("bug in the projector")


def _tables(store: Store) -> dict[str, list]:
    return {
        "totals": store.query("SELECT * FROM totals ORDER BY counter").to_pylist(),
        "count": store.query("SELECT n FROM message_count").to_pylist(),
    }


def test_incremental_updates_equal_a_rebuild(store_dir, registry):
    rng = random.Random(7)
    with Store.init(store_dir, registry, projectors=[Totals()]) as store:
        store._runner.chunk = 7  # many small chunks, as a long-running writer sees them
        for step in range(60):
            events = [
                counter(rng.randint(-5, 9), version=rng.choice([1, 2]), name=rng.choice("abc"))
                for _ in range(rng.randint(0, 4))
            ]
            store.append("count:x", events + messages(rng.randint(0, 2), f"s{step}"))
            if rng.random() < 0.4:
                store.catch_up()
        incremental = _tables(store)
        assert store.rebuild("totals") == {"totals": store.head_position()}
        assert _tables(store) == incremental
    expected = {}
    with Store.open(store_dir, registry, read_only=True) as ro:
        for e in ro.read(event_types=["CounterIncremented"]):
            expected[e.payload["counter"]] = expected.get(e.payload["counter"], 0) + e.payload["by"]
    assert {r["counter"]: r["total"] for r in incremental["totals"]} == expected
    # upcast before folding: v1 events carry the unit their upcaster gives
    assert {r["unit"] for r in incremental["totals"]} <= {"count", "steps"}


def test_a_new_projector_version_rebuilds(store_dir, registry):
    with Store.init(store_dir, registry, projectors=[Totals()]) as store:
        store.append("count:x", [counter(2), counter(3)])
        store.catch_up()

    class TotalsV2(Totals):
        version = 2

    with Store.open(store_dir, registry, projectors=[TotalsV2()]) as store:
        assert store.query("SELECT total FROM totals").to_pylist() == [{"total": 5}]
        assert store._runner.positions()["totals"] == (2, 2)


def test_an_event_its_projector_fails_on_is_refused_and_nothing_changes(store_dir, registry):
    """Commits fold their own events: a projector that fails refuses the append."""
    store = Store.init(store_dir, registry, projectors=[Exploding()])
    with pytest.raises(RuntimeError, match="bug"):
        store.append("count:x", [counter(1)])
    assert store.head_position() == 0
    assert store._runner.positions()["exploding"][1] == 0
    assert store.query("SELECT count(*) AS n FROM exploding_totals").to_pylist() == [{"n": 0}]
    store.close()
    Store.open(store_dir, registry).close()


def test_a_failing_catch_up_leaves_its_tables_and_position_untouched(store_dir, registry):
    with Store.init(store_dir, registry) as store:  # written before the projector existed
        store.append("count:x", [counter(1)])
    with pytest.raises(RuntimeError, match="bug"):
        Store.open(store_dir, registry, projectors=[Exploding()])
    with Store.open(store_dir, registry) as store:
        assert store.query("SELECT count(*) AS n FROM events").to_pylist() == [{"n": 1}]
        assert store.query("SELECT count(*) AS n FROM exploding_totals").to_pylist() == [{"n": 0}]
        cur = store.recorder.cursor()
        assert cur.execute("SELECT position FROM meta.projections WHERE name = 'exploding'"
                           ).fetchall() == [(0,)]
        cur.close()


def test_projection_as_of_a_position_and_a_time(store_dir, registry):
    with Store.init(store_dir, registry, projectors=[Totals()]) as store:
        store.append("count:x", [counter(1), counter(10)])
        middle = store.read()[-1].recorded_at
        store.append("count:x", [counter(100)])
        at_two = store.project_as_of(until=2)
        assert at_two.execute("SELECT total FROM totals").fetchall() == [(11,)]
        at_time = store.project_as_of(until_time=middle)
        assert at_time.execute("SELECT total FROM totals").fetchall() == [(11,)]
        assert store.query("SELECT total FROM totals").to_pylist() == [{"total": 111}]


class _Folds(Totals):
    """Totals under another name that counts its folds."""

    name, tables = "folds", ("fold_totals",)
    folded = 0

    def create(self, con):
        con.execute("CREATE TABLE fold_totals (n BIGINT)")

    def apply(self, con, events):
        type(self).folded += 1


def test_a_query_as_of_rebuilds_only_what_it_reads(store_dir, registry):
    with Store.init(store_dir, registry, projectors=[Totals(), _Folds()]) as store:
        store.append("count:x", [counter(1), counter(10)])
        store.append("count:x", [counter(100)])
        _Folds.folded = 0
        assert store.query("SELECT total FROM totals", until=2).to_pylist() == [{"total": 11}]
        assert _Folds.folded == 0  # fold_totals is not read: not rebuilt
        assert store.query("SELECT count(*) AS n FROM fold_totals f, events e", until=2
                           ).to_pylist() == [{"n": 0}]
        assert _Folds.folded == 1
        assert store.query("SELECT count(*) AS n FROM events", until=2).to_pylist() == [{"n": 2}]
        assert store.query("SELECT version FROM streams", until=2).to_pylist() == [
            {"version": 2}]
