"""A generic event store on DuckDB and Parquet; it knows nothing of WildLIFT.

Layers, bottom up: the envelope (``events``), schemas, the recorder contract and its
backends (``base``, ``memory``, ``duckdb_backend``), then artifacts, inbox segments,
projections, read-only SQL, snapshots, export and verify, gathered by ``Store``.
"""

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
