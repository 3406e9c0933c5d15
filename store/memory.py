"""An in-memory recorder: the reference backend for the contract suite and fast tests."""

from __future__ import annotations

import datetime as dt
import threading

import pyarrow as pa
import pyarrow.compute as pc

from store.base import (
    UTC,
    CommitRequest,
    ReadFilter,
    Recorder,
    StoredRef,
    plan_group,
)
from store.events import LOG_SCHEMA
from store.schemas import SchemaRegistry


class MemoryRecorder(Recorder):
    """Keeps the log in Python lists; nothing survives the process."""

    def __init__(self, schemas: SchemaRegistry, *, default_actor: str = "system") -> None:
        super().__init__(schemas, default_actor=default_actor)
        self._tables: list[pa.Table] = []
        self._by_id: dict[int, StoredRef] = {}
        self._versions: dict[str, int] = {}
        self._head = 0
        self._last_time: dt.datetime | None = None
        # Readers take only this lock, held while a commit publishes its rows, so they
        # never wait behind a commit in flight (and never see half of one).
        self._publish_lock = threading.Lock()

    def _commit_requests(self, group: list[CommitRequest]) -> None:
        ids = [i for request in group for batch in request.batches for i in batch.event_ids]
        streams = {b.stream_id for request in group for b in request.batches}
        plan, outcomes = plan_group(
            group,
            existing={i: self._by_id[i] for i in ids if i in self._by_id},
            stream_versions={s: self._versions.get(s, 0) for s in streams},
            head_position=self._head,
            last_recorded_at=self._last_time,
            now=dt.datetime.now(UTC),
        )
        for request, outcome in zip(group, outcomes, strict=True):
            if request.hook is not None and not isinstance(outcome, Exception):
                request.hook(None, outcome)
        if self._test_pause_before_commit is not None:
            self._test_pause_before_commit()
        if plan.chunks:
            table = plan.to_arrow()
            for chunk in plan.chunks:
                self._by_id.update(chunk.stored())
            with self._publish_lock:
                self._tables.append(table)
                for stream, (version, _) in plan.stream_heads.items():
                    self._versions[stream] = version
                self._head = plan.head_position
            self._last_time = plan.recorded_at
        for request, outcome in zip(group, outcomes, strict=True):
            request.finish(outcome)

    def stream_version(self, stream_id: str) -> int:
        return self._versions.get(stream_id, 0)

    def head_position(self) -> int:
        return self._head

    def position_at(self, time: dt.datetime) -> int:
        table = self.read_raw(ReadFilter(until_time=time))
        return table.column("global_position")[-1].as_py() if table.num_rows else 0

    def read_raw(self, where: ReadFilter) -> pa.Table:
        with self._publish_lock:
            tables = list(self._tables)
        table = pa.concat_tables(tables) if tables else LOG_SCHEMA.empty_table()
        mask = pc.greater(table.column("global_position"), where.after)
        if where.until is not None:
            mask = pc.and_(mask, pc.less_equal(table.column("global_position"), where.until))
        if where.until_time is not None:
            mask = pc.and_(
                mask,
                pc.less_equal(
                    table.column("recorded_at"),
                    pa.scalar(where.until_time, LOG_SCHEMA.field("recorded_at").type),
                ),
            )
        if where.stream_id is not None:
            mask = pc.and_(mask, pc.equal(table.column("stream_id"), where.stream_id))
        if where.event_types is not None:
            mask = pc.and_(
                mask,
                pc.is_in(
                    table.column("event_type"), value_set=pa.array(where.event_types, pa.string())
                ),
            )
        table = table.filter(mask)
        if where.limit is not None:
            table = table.slice(0, where.limit)
        return table.combine_chunks()
