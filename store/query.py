"""Read-only SQL: one statement, and only statements that read the store.

The statement type comes from DuckDB's own parser, so a write cannot hide behind
comments, CTEs or odd spacing. Processes other than the writer also run queries on a
read-only connection, where the engine itself refuses writes. Reading the machine's
files is refused too (``read_text('/etc/passwd')``, ``FROM 'secrets.csv'``, ``glob``):
the statement's syntax tree (DuckDB's ``json_serialize_sql``) may name tables and views,
and call only the table functions that make rows out of nothing.
"""

from __future__ import annotations

import json
import re
import threading
from collections.abc import Iterator, Sequence
from typing import Any

import duckdb
import pyarrow as pa

from store.errors import QueryError, ReadOnlyQueryError

_READ_TYPES = {duckdb.StatementType.SELECT}
_EXPLAIN_RE = re.compile(r"^\s*EXPLAIN(\s+ANALYZE)?\s+", re.IGNORECASE)
_ROW_FUNCTIONS = {"range", "generate_series", "unnest"}
_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
# The texts judged read-only: the verdict depends on the text alone, and the services ask
# the same parameterised statements over and over.
_READ_ONLY: dict[str, None] = {}
_KEEP = 512
_parser_lock = threading.Lock()
_parser_con: duckdb.DuckDBPyConnection | None = None


def _parser() -> duckdb.DuckDBPyConnection:
    """An in-memory database only ever used to parse, made on first use: a DuckDB database
    costs about 30 ms to create, more than a CLI edit's statements."""
    global _parser_con
    with _parser_lock:
        if _parser_con is None:
            _parser_con = duckdb.connect()
        return _parser_con.cursor()


def check_read_only(sql: str, con: duckdb.DuckDBPyConnection | None = None) -> str:
    """Return ``sql`` if it is one statement that only reads, else raise.

    ``con`` is a connection to parse on (the one the statement will run on; parsing reads
    no data); without one, a private in-memory database.

    Raises:
        ReadOnlyQueryError: several statements, or one that writes or changes settings.
        QueryError: the SQL does not parse.
    """
    if sql in _READ_ONLY:
        return sql
    if con is None:
        with _parser() as parser:
            return _judge(sql, parser)
    return _judge(sql, con)


def _judge(sql: str, con: duckdb.DuckDBPyConnection) -> str:
    statements = _parse(sql, con)
    if len(statements) != 1:
        raise ReadOnlyQueryError(f"one statement at a time, got {len(statements)}")
    kind = statements[0].type
    if kind == duckdb.StatementType.EXPLAIN:
        # EXPLAIN ANALYZE runs its statement: judge the statement it explains.
        inner = _parse(_EXPLAIN_RE.sub("", sql, count=1), con)
        kind = inner[0].type if len(inner) == 1 else kind
    if kind not in _READ_TYPES:
        raise ReadOnlyQueryError(f"{kind.name} statements are not allowed: queries are read-only")
    _check_sources(_EXPLAIN_RE.sub("", sql, count=1), con)
    if len(_READ_ONLY) >= _KEEP:
        _READ_ONLY.clear()
    _READ_ONLY[sql] = None
    return sql


def _tree(sql: str, con: duckdb.DuckDBPyConnection) -> dict[str, Any]:
    tree = json.loads(con.execute("SELECT json_serialize_sql(?)", [sql]).fetchall()[0][0])
    if tree.get("error"):
        raise QueryError(f"SQL does not parse: {tree.get('error_message', 'unknown error')}")
    return tree


def tables_read(sql: str) -> set[str]:
    """The names of the tables and views a SELECT reads (lower case; CTE names too)."""
    with _parser() as parser:
        return {str(node.get("table_name", "")).lower() for node in _nodes(_tree(sql, parser))
                if node.get("type") == "BASE_TABLE"}


def _check_sources(sql: str, con: duckdb.DuckDBPyConnection) -> None:
    """Refuse a SELECT that reads anything but the store's tables and views."""
    for node in _nodes(_tree(sql, con)):
        kind = node.get("type")
        if kind == "TABLE_FUNCTION":
            name = str(node.get("function", {}).get("function_name", "?"))
            if name.lower() not in _ROW_FUNCTIONS:
                raise ReadOnlyQueryError(f"table function {name}() is not allowed: queries "
                                         "read the store's tables and views only")
        elif kind == "BASE_TABLE" and not _NAME_RE.fullmatch(str(node.get("table_name", ""))):
            raise ReadOnlyQueryError(f"{node.get('table_name')!r} is not a table or view: "
                                     "queries read the store's tables and views only")


def _nodes(value: Any) -> Iterator[dict[str, Any]]:
    if isinstance(value, dict):
        yield value
        for child in value.values():
            yield from _nodes(child)
    elif isinstance(value, list):
        for child in value:
            yield from _nodes(child)


# Keywords that read like names (face or side columns): bare, outside a join or a call,
# they are the usual reason a query does not parse.
_NAME_LIKE_KEYWORDS = re.compile(
    r"(?<![.\w])(left|right)(?!\s*\(|\s+(join|outer|semi|anti)\b)(?!\w)", re.IGNORECASE)
_QUOTED = re.compile(r"'(?:[^']|'')*'|\"(?:[^\"]|\"\")*\"")


def _parse(sql: str, con: duckdb.DuckDBPyConnection) -> list[Any]:
    try:
        return list(con.extract_statements(sql))
    except duckdb.Error as error:
        message = f"SQL does not parse: {str(error).splitlines()[0]}"
        bare = sorted({m.group(1).lower() for m in _NAME_LIKE_KEYWORDS.finditer(
            _QUOTED.sub("''", sql))})
        if bare:
            words = " and ".join(bare)
            verb = "is an SQL keyword" if len(bare) == 1 else "are SQL keywords"
            quoted = " and ".join(f'"{w}"' for w in bare)
            message += (f" ({words} {verb}: quote {quoted} to name a column, or write "
                        f"'{bare[0]}' for the text)")
        raise QueryError(message) from None


def run_query(
    con: duckdb.DuckDBPyConnection, sql: str, params: Sequence[Any] | None = None
) -> pa.Table:
    """Run a read-only query and return its rows as Arrow."""
    check_read_only(sql, con)
    try:
        return con.sql(sql, params=list(params) if params else None).to_arrow_table()
    except duckdb.Error as error:
        raise QueryError(str(error).splitlines()[0]) from None


def run_rows(
    con: duckdb.DuckDBPyConnection, sql: str, params: Sequence[Any] | None = None
) -> list[dict[str, Any]]:
    """Run a read-only query and return its rows as dicts of DuckDB's Python values: for a
    few rows, several times cheaper than Arrow."""
    check_read_only(sql, con)
    try:
        cur = con.execute(sql, list(params) if params else [])
        names = [column[0] for column in cur.description]
        return [dict(zip(names, row, strict=True)) for row in cur.fetchall()]
    except duckdb.Error as error:
        raise QueryError(str(error).splitlines()[0]) from None
