"""The service layer's store handling: a process that holds the store lends it."""

from __future__ import annotations

import threading

import pytest

from wildlift import service
from wildlift.errors import InputError
from wildlift.events import NoteAdded


def note(text: str):
    return NoteAdded(video_id="v1", text=text).to_new_event(actor="user:test")


def test_a_held_store_is_lent_to_every_call_and_closed_once(tmp_path):
    path = tmp_path / "s"
    service.init_store(path)
    with service.holding(path) as held:
        for i in range(3):
            with service.open_store(path) as lent:
                lent.append("note:v1", [note(f"n{i}")])
        with service.open_for_reading(path) as reader:
            assert reader.query("SELECT count(*) AS n FROM notes").to_pylist()[0]["n"] == 3
        assert held.query("SELECT count(*) AS n FROM notes").to_pylist()[0]["n"] == 3
        with pytest.raises(InputError, match="already holds"):
            with service.holding(path):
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
                with service.open_store(path) as lent:
                    lent.append(f"note:t{k}", [note(f"{k}-{i}")])
        except Exception as error:  # noqa: BLE001  (reported below)
            errors.append(error)

    with service.holding(path) as held:
        threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors
        assert held.query("SELECT count(*) AS n FROM notes").to_pylist()[0]["n"] == 40
