from __future__ import annotations

import sys
from pathlib import Path

import pytest

# Test helpers live beside the tests; the suite is not an installed package.
sys.path.insert(0, str(Path(__file__).parent))

from support.events import make_registry  # noqa: E402

from store import DuckDBRecorder, MemoryRecorder, SchemaRegistry, Store  # noqa: E402


@pytest.fixture(scope="session")
def registry() -> SchemaRegistry:
    return make_registry()


@pytest.fixture(params=["memory", "duckdb", "duckdb-known-ids"])
def recorder(request, registry, tmp_path, monkeypatch):
    """Each backend in turn: the contract suite runs against both, DuckDB's also with its
    in-memory id filter (`store.idfilter`) from the first append."""
    if request.param == "memory":
        rec = MemoryRecorder(registry)
    else:
        if request.param == "duckdb-known-ids":
            monkeypatch.setattr("store.duckdb_backend.BUILD_FROM", 0)
        rec = DuckDBRecorder(tmp_path / "events.duckdb", registry)
    yield rec
    rec.close()


@pytest.fixture
def store_dir(tmp_path) -> Path:
    return tmp_path / "store"


@pytest.fixture
def store(store_dir, registry):
    s = Store.init(store_dir, registry)
    yield s
    s.close()
