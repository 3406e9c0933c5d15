"""A generic event store on DuckDB and Parquet; it knows nothing of WildLIFT.

Layers, bottom up: the envelope (``events``), schemas, the recorder contract and its
backends (``base``, ``memory``, ``duckdb_backend``), then artifacts, inbox segments,
projections, read-only SQL, snapshots, export and verify, gathered by ``Store``.
"""

import importlib
from typing import TYPE_CHECKING, Any

# Public names and the module that defines each, imported on first use: `store.errors`
# alone (what the CLI needs to print an error) must not pull in DuckDB and Arrow.
_EXPORTS = {
    "ArtifactRef": "store.artifacts",
    "ArtifactStore": "store.artifacts",
    "ReadFilter": "store.base",
    "Recorder": "store.base",
    "IngestReport": "store.directory",
    "Store": "store.directory",
    "DuckDBRecorder": "store.duckdb_backend",
    "AlreadyOpenError": "store.errors",
    "ArtifactError": "store.errors",
    "ConcurrencyError": "store.errors",
    "DuplicateEventError": "store.errors",
    "NotAStoreError": "store.errors",
    "QueryError": "store.errors",
    "ReadOnlyQueryError": "store.errors",
    "SchemaError": "store.errors",
    "SegmentError": "store.errors",
    "SegmentRejectedError": "store.errors",
    "StoreError": "store.errors",
    "StoreFormatError": "store.errors",
    "StoreLockedError": "store.errors",
    "AppendBatch": "store.events",
    "AppendResult": "store.events",
    "NewEvent": "store.events",
    "RecordedEvent": "store.events",
    "uuid7": "store.ids",
    "await_segment": "store.inbox",
    "write_segment": "store.inbox",
    "MemoryRecorder": "store.memory",
    "Projector": "store.projections",
    "registered": "store.projections",
    "check_read_only": "store.query",
    "tables_read": "store.query",
    "SchemaRegistry": "store.schemas",
    "VerifyReport": "store.verify",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'store' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])


if TYPE_CHECKING:
    from store.artifacts import ArtifactRef as ArtifactRef
    from store.artifacts import ArtifactStore as ArtifactStore
    from store.base import ReadFilter as ReadFilter
    from store.base import Recorder as Recorder
    from store.directory import IngestReport as IngestReport
    from store.directory import Store as Store
    from store.duckdb_backend import DuckDBRecorder as DuckDBRecorder
    from store.errors import AlreadyOpenError as AlreadyOpenError
    from store.errors import ArtifactError as ArtifactError
    from store.errors import ConcurrencyError as ConcurrencyError
    from store.errors import DuplicateEventError as DuplicateEventError
    from store.errors import NotAStoreError as NotAStoreError
    from store.errors import QueryError as QueryError
    from store.errors import ReadOnlyQueryError as ReadOnlyQueryError
    from store.errors import SchemaError as SchemaError
    from store.errors import SegmentError as SegmentError
    from store.errors import SegmentRejectedError as SegmentRejectedError
    from store.errors import StoreError as StoreError
    from store.errors import StoreFormatError as StoreFormatError
    from store.errors import StoreLockedError as StoreLockedError
    from store.events import AppendBatch as AppendBatch
    from store.events import AppendResult as AppendResult
    from store.events import NewEvent as NewEvent
    from store.events import RecordedEvent as RecordedEvent
    from store.ids import uuid7 as uuid7
    from store.inbox import await_segment as await_segment
    from store.inbox import write_segment as write_segment
    from store.memory import MemoryRecorder as MemoryRecorder
    from store.projections import Projector as Projector
    from store.projections import registered as registered
    from store.query import check_read_only as check_read_only
    from store.query import tables_read as tables_read
    from store.schemas import SchemaRegistry as SchemaRegistry
    from store.verify import VerifyReport as VerifyReport
