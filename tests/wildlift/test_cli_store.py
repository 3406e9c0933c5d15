"""The store commands through click's runner: output, exit codes, one-line errors."""

from __future__ import annotations

import datetime as dt
import json
import time
import uuid

import click
import duckdb
import pytest
from click.testing import CliRunner
from support.holder import holding

from wildlift.cli import main

NOTE = {
    "event_type": "NoteAdded",
    "schema_version": 1,
    "payload": {"video_id": "v1", "text": "zebra limps", "frame": 12},
}


def run(*args: str, ok: bool = True):
    result = CliRunner().invoke(main, list(args), catch_exceptions=False)
    if ok:
        assert result.exit_code == 0, result.output
    return result


@pytest.fixture
def store_path(tmp_path):
    path = tmp_path / "survey"
    assert "created" in run("store", "init", "--store", str(path)).output
    return path


def append(store_path, file, *options, stream="video:v1", ok=True):
    """``wildlift store append`` of a JSONL file."""
    return run(
        "store",
        "append",
        "--store",
        str(store_path),
        "--stream",
        stream,
        *options,
        str(file),
        ok=ok,
    )


def query_json(store_path, sql, *options):
    """``wildlift query --format json`` parsed."""
    out = run("query", "--store", str(store_path), "--format", "json", *options, sql).stdout
    return json.loads(out)


def jsonl(tmp_path, *records, name="events.jsonl"):
    file = tmp_path / name
    file.write_text("".join(json.dumps(r) + "\n" for r in records))
    return file


def test_init_is_idempotent_and_refuses_a_foreign_folder(store_path, tmp_path):
    assert "already a store" in run("store", "init", "--store", str(store_path)).output
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "a.jpg").write_bytes(b"x")
    result = run("store", "init", "--store", str(foreign), ok=False)
    assert result.exit_code == 1
    assert result.output.strip() == f"Error: {foreign} exists and is not an empty folder"


def test_append_log_query_round_trip(store_path, tmp_path):
    event_id = str(uuid.uuid4())
    file = jsonl(
        tmp_path,
        {**NOTE, "event_id": event_id},
        {
            **NOTE,
            "payload": {"video_id": "v1", "text": "second"},
            "actor": "user:ana",
            "event_id": str(uuid.uuid4()),
        },
    )
    out = append(store_path, file, "--expected-version", "0").output
    assert "appended 2 events to video:v1 (now version 2), positions 1..2" in out
    again = append(store_path, file, "--expected-version", "0").output
    assert "already stored" in again

    lines = run("store", "log", "--store", str(store_path), "--format", "jsonl").output
    records = [json.loads(line) for line in lines.splitlines()]
    assert [r["event_id"] for r in records][:1] == [event_id]
    assert [r["actor"] for r in records][1] == "user:ana"
    assert records[0]["payload"] == NOTE["payload"]
    assert (
        run(
            "store", "log", "--store", str(store_path), "--as-of", "1", "--format", "jsonl"
        ).output.count("\n")
        == 1
    )
    assert (
        run(
            "store", "log", "--store", str(store_path), "--from", "2", "--format", "jsonl"
        ).output.count("\n")
        == 1
    )
    table = run("store", "log", "--store", str(store_path)).output
    assert "NoteAdded" in table and "zebra limps" in table

    notes = query_json(store_path, "SELECT video_id, frame, text FROM notes ORDER BY 1, text")
    assert notes == [
        {"video_id": "v1", "frame": None, "text": "second"},
        {"video_id": "v1", "frame": 12, "text": "zebra limps"},
    ]
    as_csv = run(
        "query",
        "--store",
        str(store_path),
        "--format",
        "csv",
        "SELECT count(*) AS n, 1 AS n FROM events",
    ).output
    assert as_csv == "n,n\n2,1\n"


def test_log_as_of_a_time(store_path, tmp_path):
    append(store_path, jsonl(tmp_path, NOTE))
    time.sleep(0.05)
    cut = dt.datetime.now(dt.UTC).replace(tzinfo=None).isoformat()  # naive: read as UTC
    time.sleep(0.05)
    append(store_path, jsonl(tmp_path, NOTE, name="more.jsonl"))
    out = run("store", "log", "--store", str(store_path), "--as-of", cut, "--format", "jsonl")
    assert out.output.count("\n") == 1


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        (['{"event_type": "NoteAdded"'], "events.jsonl:1: not JSON"),
        ([json.dumps(NOTE), "[1, 2]"], "events.jsonl:2: each line must be a JSON object"),
        ([json.dumps({**NOTE, "colour": "red"})], "events.jsonl:1: unknown keys ['colour']"),
        (
            [json.dumps({"event_type": "NoteAdded", "payload": {}})],
            "missing keys ['schema_version']",
        ),
        (
            [json.dumps({**NOTE, "payload": {"video_id": "v1"}})],
            'NoteAdded v1 payload invalid at /: "text" is a required property',
        ),
        (
            [json.dumps({**NOTE, "payload": {"video_id": "v1", "text": "x", "frame": -2}})],
            "payload invalid at /frame",
        ),
        ([json.dumps({**NOTE, "schema_version": 7})], "NoteAdded v7 is newer than this program"),
        ([json.dumps({**NOTE, "event_type": "BoxMoved"})], "unknown event type 'BoxMoved'"),
        ([json.dumps({**NOTE, "event_id": "not-a-uuid"})], "events.jsonl:1:"),
        ([""], "no events"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(store_path, tmp_path, lines, message):
    file = tmp_path / "events.jsonl"
    file.write_text("\n".join(lines) + "\n")
    result = append(store_path, file, ok=False)
    assert result.exit_code == 1
    assert result.output.startswith("Error: ") and result.output.count("\n") == 1
    assert message in result.output
    assert json.loads(run("store", "stats", "--store", str(store_path)).output)["events"] == 0


def test_stale_expected_version_is_a_clear_error(store_path, tmp_path):
    file = jsonl(tmp_path, NOTE)
    append(store_path, file)
    result = append(
        store_path, jsonl(tmp_path, NOTE, name="b.jsonl"), "--expected-version", "0", ok=False
    )
    assert result.output == (
        "Error: stream 'video:v1' is at version 1, not the expected 0; reload it and retry\n"
    )


@pytest.mark.parametrize(
    ("command", "extra", "message"),
    [
        (["store", "append"], ["--stream", "Video One", "FILE"], "stream id must look like"),
        (["query"], ["DROP TABLE events"], "DROP statements are not allowed"),
        (["query"], ["SELECT * FROM nowhere"], "nowhere"),
        (["store", "log"], ["--as-of", "yesterday"], "neither a position nor an ISO time"),
    ],
)
def test_errors_are_one_line(store_path, tmp_path, command, extra, message):
    extra = [str(jsonl(tmp_path, NOTE)) if a == "FILE" else a for a in extra]
    result = run(*command, "--store", str(store_path), *extra, ok=False)
    assert result.exit_code == 1 and message in result.output
    assert result.output.count("\n") == 1


def test_not_a_store(tmp_path):
    for args in (
        ["store", "log"],
        ["store", "verify"],
        ["query", "SELECT 1"],
        ["store", "stats"],
        ["store", "ingest"],
    ):
        result = run(*args, "--store", str(tmp_path / "nothing"), ok=False)
        assert result.exit_code == 1
        assert "is not an event store" in result.output and result.output.count("\n") == 1


def test_store_defaults_to_the_environment(store_path, tmp_path, monkeypatch):
    monkeypatch.setenv("WILDLIFT_STORE", str(store_path))
    run("store", "append", "--stream", "video:v1", str(jsonl(tmp_path, NOTE)))
    assert json.loads(run("store", "stats").output)["events"] == 1


def test_stats_verify_export_and_ingest(store_path, tmp_path):
    append(store_path, jsonl(tmp_path, NOTE))
    append(
        store_path,
        jsonl(
            tmp_path,
            {**NOTE, "payload": {"video_id": "v1", "track_id": 3, "text": "t"}},
            name="t.jsonl",
        ),
        stream="track:v1:3",
    )
    stats = json.loads(run("store", "stats", "--store", str(store_path)).output)
    assert stats["events"] == 2 and stats["streams_by_kind"] == {"track": 1, "video": 1}
    assert stats["events_by_type"] == {"NoteAdded": 2}
    verify = run("store", "verify", "--store", str(store_path)).output
    assert verify.count("ok ") == 9 and "FAULT" not in verify

    out = tmp_path / "log"
    assert (
        "wrote 2 events in 2 files"
        in run("store", "export-parquet", "--store", str(store_path), str(out)).output
    )
    kinds = duckdb.sql(
        f"SELECT kind, video FROM read_parquet('{out}/**/*.parquet', "
        "hive_partitioning=true) ORDER BY kind"
    ).fetchall()
    assert kinds == [("track", "v1"), ("video", "v1")]
    assert "ingested 0 segments" in run("store", "ingest", "--store", str(store_path)).output


def test_verify_fails_loudly_on_damage(store_path, tmp_path):
    append(store_path, jsonl(tmp_path, NOTE))
    con = duckdb.connect(str(store_path / "events.duckdb"))
    con.execute(
        "INSERT INTO events SELECT 7, uuid(), stream_id, 2, event_type, schema_version, "
        "payload, actor, recorded_at, NULL, NULL FROM events"
    )
    con.close()
    result = run("store", "verify", "--store", str(store_path), ok=False)
    assert result.exit_code == 1
    assert "FAULT positions" in result.output
    assert result.output.strip().splitlines()[-1].startswith("Error: 2 check(s) failed")


def test_every_command_has_help_with_an_example():
    def walk(command, path):
        yield path, command
        if isinstance(command, click.Group):
            for name in command.list_commands(click.Context(command)):
                yield from walk(command.get_command(click.Context(command), name),
                                [*path, name])

    commands = list(walk(main, ["wildlift"]))
    assert len(commands) >= 10
    for path, _ in commands:
        result = CliRunner().invoke(main, [*path[1:], "--help"])
        assert result.exit_code == 0, path
        assert "Example:" in result.output, f"{' '.join(path)} has no example"


@pytest.mark.slow
def test_while_another_process_holds_the_store(store_path, tmp_path):
    """Writes become inbox segments, reads use the snapshot; nothing fails on the lock."""
    append(store_path, jsonl(tmp_path, NOTE))
    setup = f"""
        from pathlib import Path
        from wildlift import service
        store = service.open_store(Path({str(store_path)!r}))
        store.write_snapshot()
        store.start_background(interval_s=0.2)
    """
    notes_sql = "SELECT text FROM notes ORDER BY global_position"
    with holding(setup, "store.close()") as holder:
        file = jsonl(
            tmp_path,
            {**NOTE, "payload": {"video_id": "v1", "text": "while held"}},
            name="held.jsonl",
        )
        out = append(store_path, file, "--expected-version", "1").output
        assert f"held by process {holder.pid}: wrote inbox segment" in out
        result = run("query", "--store", str(store_path), "--format", "json", notes_sql)
        assert "read its snapshot from" in result.stderr
        deadline = time.monotonic() + 20  # the holder ingests and refreshes its snapshot
        texts: list[str] = []
        while time.monotonic() < deadline and texts != ["zebra limps", "while held"]:
            time.sleep(0.2)
            texts = [r["text"] for r in query_json(store_path, notes_sql)]
        assert texts == ["zebra limps", "while held"]
        ingest = run("store", "ingest", "--store", str(store_path), ok=False)
        assert ingest.exit_code == 1 and f"held by process {holder.pid}" in ingest.output
    assert "FAULT" not in run("store", "verify", "--store", str(store_path)).output


def test_query_as_of_sees_the_past(store_path, tmp_path):
    append(store_path, jsonl(tmp_path, NOTE))
    append(
        store_path,
        jsonl(tmp_path, {**NOTE, "payload": {"video_id": "v1", "text": "later"}}, name="b.jsonl"),
    )

    def texts(*options):
        rows = query_json(store_path, "SELECT text FROM notes ORDER BY global_position", *options)
        return [r["text"] for r in rows]

    assert texts() == ["zebra limps", "later"]
    assert texts("--as-of", "1") == ["zebra limps"]
    counts = "SELECT count(*) AS n, max(version) AS v FROM events, streams"
    assert query_json(store_path, counts, "--as-of", "1") == [{"n": 1, "v": 1}]
