"""A store is a directory: what counts as one, and what is refused."""

from __future__ import annotations

import json

import pytest
from support.events import messages

from store import NotAStoreError, Store, StoreError, StoreFormatError


def test_layout_of_a_new_store(store, store_dir):
    for name in ("events.duckdb", "artifacts", "inbox", "inbox/rejected", "views", "store.json"):
        assert (store_dir / name).exists(), name
    marker = json.loads((store_dir / "store.json").read_text())
    assert marker["format"] == "event-store" and marker["format_version"] == 1


def test_init_refuses_a_store_and_a_folder_with_files(store, store_dir, registry, tmp_path):
    with pytest.raises(StoreError, match="already a store"):
        Store.init(store_dir, registry)
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    with pytest.raises(NotAStoreError, match="not an empty folder"):
        Store.init(busy, registry)
    assert sorted(p.name for p in busy.iterdir()) == ["notes.txt"]


@pytest.mark.parametrize("read_only", [False, True])
def test_open_refuses_what_is_not_a_store(tmp_path, registry, read_only):
    with pytest.raises(NotAStoreError, match="no such folder"):
        Store.open(tmp_path / "missing", registry, read_only=read_only)
    (tmp_path / "plain").mkdir()
    with pytest.raises(NotAStoreError, match="no store.json"):
        Store.open(tmp_path / "plain", registry, read_only=read_only)
    (tmp_path / "plain" / "store.json").write_text("{not json")
    with pytest.raises(NotAStoreError, match="damaged"):
        Store.open(tmp_path / "plain", registry, read_only=read_only)
    assert not (tmp_path / "plain" / "events.duckdb").exists()


def test_a_store_format_from_the_future_is_refused(store, store_dir, registry):
    store.append("chat:a", messages(1))
    store.close()
    marker = json.loads((store_dir / "store.json").read_text())
    (store_dir / "store.json").write_text(json.dumps({**marker, "format_version": 99}))
    with pytest.raises(StoreFormatError, match="newer than this program"):
        Store.open(store_dir, registry)


def test_read_only_store_refuses_writes_and_reads(store, store_dir, registry):
    store.append("chat:a", messages(2))
    store.close()
    with Store.open(store_dir, registry, read_only=True) as ro:
        assert not ro.writable
        assert ro.head_position() == 2
        with pytest.raises(StoreError, match="read-only"):
            ro.append("chat:a", messages(1))
        with pytest.raises(StoreError, match="read-only"):
            ro.ingest_inbox()
