"""Read-only SQL: one statement, and only statements that read.

The statement type comes from DuckDB's own parser, so a write cannot hide behind
comments, CTEs or odd spacing. Processes other than the writer also run queries on a
read-only connection, where the engine itself refuses writes.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import duckdb
import pyarrow as pa

from store.errors import QueryError, ReadOnlyQueryError

_READ_TYPES = {duckdb.StatementType.SELECT}
_EXPLAIN_RE = re.compile(r"^\s*EXPLAIN(\s+ANALYZE)?\s+", re.IGNORECASE)


def check_read_only(sql: str) -> str:
    """Return ``sql`` if it is one statement that only reads, else raise.

    Raises:
        ReadOnlyQueryError: several statements, or one that writes or changes settings.
        QueryError: the SQL does not parse.
    """
    statements = _parse(sql)
    if len(statements) != 1:
        raise ReadOnlyQueryError(f"one statement at a time, got {len(statements)}")
    kind = statements[0].type
    if kind == duckdb.StatementType.EXPLAIN:
        # EXPLAIN ANALYZE runs its statement: judge the statement it explains.
        inner = _parse(_EXPLAIN_RE.sub("", sql, count=1))
        kind = inner[0].type if len(inner) == 1 else kind
    if kind not in _READ_TYPES:
        raise ReadOnlyQueryError(f"{kind.name} statements are not allowed: queries are read-only")
    return sql


def _parse(sql: str) -> list[Any]:
    try:
        return list(duckdb.extract_statements(sql))
    except duckdb.Error as error:
        raise QueryError(f"SQL does not parse: {str(error).splitlines()[0]}") from None


def run_query(
    con: duckdb.DuckDBPyConnection, sql: str, params: Sequence[Any] | None = None
) -> pa.Table:
    """Run a read-only query and return its rows as Arrow."""
    check_read_only(sql)
    try:
        return con.sql(sql, params=list(params) if params else None).to_arrow_table()
    except duckdb.Error as error:
        raise QueryError(str(error).splitlines()[0]) from None
