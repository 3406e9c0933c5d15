"""Which event ids a log may already hold, answered in memory (docs/architecture.md §2.6).

The idempotency check looks every new event id up in the log. Time-ordered ids (UUIDv7,
what WildLIFT makes) are newer than every stored one, and DuckDB's zone maps skip the
whole column; client-made random ids cannot be skipped, so each batch of them would scan
every id the log holds, a cost that grows with the log. The writer instead keeps the
high 64 bits of every stored id, sorted, and asks the database only about the ids whose
high bits it has seen: almost never, for new ids.
"""

from __future__ import annotations

from collections.abc import Iterable

import duckdb
import numpy as np

BUILD_FROM = 200_000
"""A log of fewer events is scanned: the scan costs less than loading its ids."""


class KnownIds:
    """The high 64 bits of every event id a log holds (a superset is harmless: each
    candidate is checked in the database)."""

    def __init__(self, con: duckdb.DuckDBPyConnection) -> None:
        # The first 16 hex digits of an id are its high 64 bits.
        high = con.execute("SELECT ('0x' || left(replace(event_id::VARCHAR, '-', ''), 16))"
                           "::UBIGINT AS high FROM events").fetchnumpy()["high"]
        self._sorted = np.sort(np.asarray(high, dtype=np.uint64))
        self._recent: set[int] = set()

    def candidates(self, ids: Iterable[int]) -> list[int]:
        """The ids whose high 64 bits a stored id has (the others are new for certain)."""
        ids = list(ids)
        if not ids:
            return []
        high = np.fromiter((i >> 64 for i in ids), dtype=np.uint64, count=len(ids))
        if len(self._sorted):
            at = np.minimum(np.searchsorted(self._sorted, high), len(self._sorted) - 1)
            found = self._sorted[at] == high
        else:
            found = np.zeros(len(ids), dtype=bool)
        return [i for i, hit in zip(ids, found.tolist(), strict=True)
                if hit or (i >> 64) in self._recent]

    def add(self, ids: Iterable[int]) -> None:
        """Count ids just committed as stored."""
        self._recent.update(i >> 64 for i in ids)
        if len(self._recent) > len(self._sorted) // 4 + 100_000:
            merged = np.fromiter(self._recent, dtype=np.uint64, count=len(self._recent))
            self._sorted = np.union1d(self._sorted, merged)
            self._recent.clear()
