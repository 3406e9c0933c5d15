"""The store session: a held session serves every call on its one store, from any thread;
a plain one opens the database per read or append; reads in one ``reading()`` see one
position."""

from __future__ import annotations

import threading

import pytest
from support.holder import holding

from store import AppendBatch
from wildlift import service
from wildlift.errors import InputError
from wildlift.events import NoteAdded
from wildlift.session import Session


def note(text: str):
    return NoteAdded(video_id="v1", text=text).to_new_event(actor="user:test")


def test_a_held_store_is_lent_to_every_call_and_closed_once(tmp_path):
    path = tmp_path / "s"
    service.init_store(path)
    with Session.hold(path) as held:
        for i in range(3):
            with held.writing() as lent:
                lent.append("note:v1", [note(f"n{i}")])
        with held.reading() as reader:
            assert reader.query("SELECT count(*) AS n FROM notes").to_pylist()[0]["n"] == 3
        assert held.query("SELECT count(*) AS n FROM notes").to_pylist()[0]["n"] == 3
        with pytest.raises(InputError, match="already holds"):
            with Session.hold(path):
                pass
    # Released: a fresh open works and sees everything.
    with service.open_store(path) as store:
        assert store.head_position() == 3


def test_calls_from_threads_are_serialised(tmp_path):
    path = tmp_path / "s"
    service.init_store(path)
    errors = []

    def work(k: int) -> None:
        try:
            for i in range(10):
                held.append([AppendBatch(stream_id=f"note:t{k}", events=[note(f"{k}-{i}")])])
        except Exception as error:  # noqa: BLE001  (reported below)
            errors.append(error)

    with Session.hold(path) as held:
        threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors
        assert held.query("SELECT count(*) AS n FROM notes").to_pylist()[0]["n"] == 40


def test_a_plain_session_holds_nothing_between_calls(tmp_path):
    path = tmp_path / "s"
    service.init_store(path)
    session = Session.open(path)
    session.append([AppendBatch(stream_id="note:v1", events=[note("a")])])
    # Nothing is left open: another writer (here, a holder) can take the store at once.
    with Session.hold(path) as held:
        assert held.query("SELECT count(*) AS n FROM notes").to_pylist()[0]["n"] == 1


def test_reads_in_one_reading_see_one_position(tmp_path):
    path = tmp_path / "s"
    service.init_store(path)
    with Session.hold(path) as held:
        seen = []
        with held.reading() as store:
            first = store.head_position()
            # Another thread's append waits for the read to end.
            t = threading.Thread(target=held.append, args=(
                [AppendBatch(stream_id="note:v1", events=[note("x")])],))
            t.start()
            t.join(timeout=0.3)
            seen.append(store.head_position())
        t.join()
        assert seen == [first]
        assert held.query("SELECT count(*) AS n FROM notes").to_pylist()[0]["n"] == 1


def test_a_held_read_sees_one_position_while_the_inbox_waits(tmp_path):
    # Another process's edit, already in the inbox: the background ingest (every second)
    # must not commit it in the middle of a read.
    import time

    from store import write_segment
    from wildlift.registry import schema_registry

    path = tmp_path / "s"
    service.init_store(path)
    with Session.hold(path) as held:
        with held.reading() as store:
            first = store.head_position()
            write_segment(path / "inbox", [AppendBatch(stream_id="note:v1",
                                                       events=[note("from elsewhere")])],
                          schema_registry())
            time.sleep(2.5)
            assert store.head_position() == first
        deadline = time.monotonic() + 10
        while held.query("SELECT count(*) AS n FROM notes").to_pylist()[0]["n"] == 0:
            assert time.monotonic() < deadline, "the inbox was never ingested"
            time.sleep(0.1)


def test_one_operation_opens_a_free_store_once(tmp_path, monkeypatch):
    import wildlift.session as session_module

    path = tmp_path / "s"
    service.init_store(path)
    opens = []
    real = session_module.open_store
    monkeypatch.setattr(session_module, "open_store",
                        lambda *a, **k: opens.append(a) or real(*a, **k))
    session = Session.open(path)
    with session.operation():
        assert session.query("SELECT count(*) AS n FROM notes").to_pylist() == [{"n": 0}]
        outcome = session.append([AppendBatch(stream_id="note:v1", events=[note("n")],
                                              expected_version=0)])
        assert session.rows("SELECT count(*) AS n FROM notes") == [{"n": 1}]
    assert outcome.results is not None and len(opens) == 1


def test_one_operation_waits_for_a_short_lived_writer_and_commits_itself(tmp_path):
    path = tmp_path / "s"
    service.init_store(path)
    # The other process lets go of the store a second after it took it.
    with holding(f"""
        import threading
        from wildlift import service
        store = service.open_store({str(path)!r})
        threading.Timer(1.0, store.close).start()
    """):
        session = Session.open(path)
        with session.operation():
            outcome = session.append([AppendBatch(stream_id="note:v1", events=[note("n")])])
    # Not an inbox segment waiting for a holder that is gone: committed, as a lone append.
    assert outcome.results is not None and outcome.segment is None


def test_one_operation_on_a_held_store_waits_for_the_lock_once(tmp_path, monkeypatch):
    import wildlift.session as session_module

    path = tmp_path / "s"
    service.init_store(path)
    with holding(f"from wildlift import service\nstore = service.open_store({str(path)!r})",
                 "store.close()") as holder:
        opens = []
        real = session_module.open_store
        monkeypatch.setattr(session_module, "open_store",
                            lambda *a, **k: opens.append(k) or real(*a, **{**k, "wait_s": 0}))
        session = Session.open(path)
        with session.operation():
            outcome = session.append([AppendBatch(stream_id="note:v1", events=[note("n")])])
    # The segment waits in the inbox for the holder; the lock was waited for once (the
    # reads' fallback tries it without waiting).
    assert outcome.segment is not None and outcome.held_by == holder.pid
    assert [k.get("wait_s") for k in opens] == [None, 0.0]
