"""Read-only SQL: DuckDB's parser decides, and anything that writes is refused."""

from __future__ import annotations

import pytest
from support.events import messages
from support.reliability import record

from store import QueryError, ReadOnlyQueryError, check_read_only

WRITES = [
    "INSERT INTO events SELECT * FROM events",
    "UPDATE streams SET version = 0",
    "DELETE FROM streams",
    "DROP TABLE streams",
    "CREATE TABLE x AS SELECT 1",
    "ALTER TABLE streams ADD COLUMN x INT",
    "COPY events TO '/tmp/leak.csv'",
    "ATTACH '/tmp/other.duckdb'",
    "DETACH other",
    "PRAGMA threads=1",
    "SET threads = 1",
    "INSTALL httpfs",
    "LOAD json",
    "CHECKPOINT",
    "VACUUM",
    "BEGIN TRANSACTION",
    "EXPORT DATABASE '/tmp/x'",
    "WITH t AS (SELECT 1) INSERT INTO streams SELECT 'a', 1, 1 FROM t",
    "EXPLAIN ANALYZE DELETE FROM streams",
    "/* a comment */ DELETE FROM streams",
    "SELECT 1; DELETE FROM streams",
]


@pytest.mark.parametrize("sql", WRITES)
def test_statements_that_write_are_refused(store, sql):
    record("security", "SQL that writes", sql=sql, refused=True)
    store.append("chat:a", messages(2))
    with pytest.raises(ReadOnlyQueryError):
        store.query(sql)
    assert store.head_position() == 2
    assert store.query("SELECT count(*) AS n FROM streams").to_pylist() == [{"n": 1}]


@pytest.mark.parametrize(
    "sql",
    [
        "SELECT count(*) FROM events",
        "  select * from streams  ",
        "FROM events LIMIT 1",
        "WITH t AS (SELECT 1 AS a) SELECT * FROM t",
        "DESCRIBE events",
        "SHOW TABLES",
        "SUMMARIZE streams",
        "EXPLAIN SELECT * FROM events",
    ],
)
def test_reads_are_allowed(store, sql):
    store.append("chat:a", messages(2))
    assert check_read_only(sql) == sql
    store.query(sql)


def test_parse_and_runtime_errors_are_query_errors(store):
    with pytest.raises(QueryError, match="does not parse"):
        store.query("SELEKT 1")
    with pytest.raises(QueryError, match="no_such_table"):
        store.query("SELECT * FROM no_such_table")


def test_query_parameters(store):
    store.append("chat:a", messages(3))
    rows = store.query(
        "SELECT stream_version FROM events WHERE stream_version > ? ORDER BY 1", [1]
    ).to_pylist()
    assert rows == [{"stream_version": 2}, {"stream_version": 3}]


FILE_READS = [
    "SELECT * FROM read_text('/etc/hostname')",
    "SELECT content FROM read_blob('/etc/passwd')",
    "SELECT * FROM '/etc/passwd'",
    "SELECT * FROM 'events.duckdb.wal'",
    "SELECT * FROM read_csv_auto('/etc/passwd')",
    "SELECT * FROM read_parquet('views/*.parquet')",
    "WITH x AS (SELECT * FROM glob('/*')) SELECT * FROM x",
    "SELECT (SELECT count(*) FROM read_json('/tmp/x.json'))",
    "EXPLAIN ANALYZE SELECT * FROM read_text('/etc/hostname')",
]


@pytest.mark.parametrize("sql", FILE_READS)
def test_reading_the_machines_files_is_refused(store, sql):
    with pytest.raises(ReadOnlyQueryError, match="tables and views only"):
        store.query(sql)
    record("security", "SQL that reads the machine's files", sql=sql, refused=True)


def test_row_making_table_functions_stay_allowed(store):
    assert store.query("SELECT count(*) AS n FROM range(5)").to_pylist() == [{"n": 5}]
    assert store.query("SELECT * FROM unnest([1, 2]) t(x)").num_rows == 2


def test_a_bare_left_or_right_gets_a_hint_to_quote_it():
    with pytest.raises(QueryError, match=r'at or near "FROM" \(left is an SQL keyword: quote '
                                         r'"left" to name a column, or write \'left\' for the '
                                         r'text\)'):
        check_read_only("SELECT left FROM face_labels")
    with pytest.raises(QueryError, match='quote "left" and "right"'):
        check_read_only("SELECT left, right, FROM t")
    # Joins, calls, quoted names and strings are not what is wrong.
    for sql in ("SELECT a FROM b LEFT JOIN c ON x RIGHT OUTER JOIN d ON y WHERE (",
                "SELECT left(s, 2), \"left\", 'right' FROM t WHERE"):
        with pytest.raises(QueryError) as error:
            check_read_only(sql)
        assert "keyword" not in str(error.value)
