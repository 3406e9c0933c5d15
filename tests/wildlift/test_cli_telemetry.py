"""``wildlift telemetry parse`` through click's runner: JSONL and CSV on stdout, problems and
a summary on stderr, one error line for an unreadable file."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from click.testing import CliRunner

from wildlift.cli import main
from wildlift.io.telemetry import CUE_FIELDS

DATA = Path(__file__).parents[1] / "data" / "telemetry"
P4RTK = DATA / "juanirache_p4_rtk.SRT"


def run(*args: str):
    return CliRunner().invoke(main, ["telemetry", "parse", *args], catch_exceptions=False)


def test_json_lines_one_object_per_cue():
    result = run(str(P4RTK))
    assert result.exit_code == 0, result.output
    rows = [json.loads(line) for line in result.stdout.splitlines()]
    assert len(rows) == 55 and list(rows[0]) == list(CUE_FIELDS)
    assert rows[0] == {
        "index": 0, "line": 1, "start": 0.0, "end": 1.0, "frame_count": None,
        "timestamp": None, "lat": -34.237922, "lon": -58.851745, "rel_alt": 85.8,
        "abs_alt": None, "focal_len": None, "dzoom_ratio": None, "gimbal_pitch": -24.4,
        "gimbal_roll": 0.0, "gimbal_yaw": 110.4, "drone_pitch": 2.7, "drone_roll": -7.0,
        "drone_yaw": 110.1, "iso": 100.0, "shutter": 0.0025, "fnum": 5.6,
    }
    assert rows[54]["start"] == 54.0 and rows[54]["gimbal_yaw"] == 111.9
    assert result.stderr == f"{P4RTK}: dji-srt-p4rtk, 55 cues, 0 skipped\n"


def test_csv_header_then_rows_with_iso_timestamps():
    path = DATA / "juanirache_TRUNC_mavic_2pro_new.SRT"
    result = run(str(path), "--format", "csv")
    assert result.exit_code == 0, result.output
    rows = list(csv.reader(io.StringIO(result.stdout)))
    assert rows[0] == list(CUE_FIELDS) and len(rows) == 21
    first = dict(zip(rows[0], rows[1], strict=True))
    assert (first["frame_count"], first["timestamp"], first["lat"], first["lon"]) == (
        "218", "2019-09-27T10:28:08.438904", "-35.080155", "-60.286702")
    assert (first["focal_len"], first["fnum"], first["gimbal_pitch"]) == ("28.0", "2.8", "")
    assert result.stderr == f"{path}: dji-srt-brackets, 20 cues, 0 skipped\n"


def test_skipped_lines_go_to_stderr_with_their_line_numbers(tmp_path):
    good = (DATA / "callmarcus_Mini5PRO_clip.SRT").read_text().split("\n")
    good[4] = good[4].replace("[latitude: 53.365108]", "[latitude: 53.3x5108]")
    good.insert(10, "%%% garbled %%%")
    path = tmp_path / "damaged.SRT"
    path.write_text("\n".join(good))
    result = run(str(path))
    assert result.exit_code == 0, result.output
    assert len(result.stdout.splitlines()) == 5
    assert result.stderr.splitlines() == [
        "line 5: unreadable latitude value '53.3x5108'",
        "line 11: unrecognised line '%%% garbled %%%'",
        f"{path}: dji-srt-brackets, 5 cues, 2 skipped",
    ]


def test_an_airdata_log_is_read_too():
    result = run(str(DATA / "airdata_sample.csv"))
    assert result.exit_code == 0, result.output
    rows = [json.loads(line) for line in result.stdout.splitlines()]
    assert len(rows) == 30 and rows[7]["start"] == 0.0
    assert rows[7]["timestamp"] == "2023-01-15T06:33:05"
    assert result.stderr.endswith("airdata-csv, 30 cues, 0 skipped\n")


def test_a_garbage_file_is_one_error_line_and_exit_1(tmp_path):
    path = tmp_path / "notes.SRT"
    path.write_text("these are not subtitles\nnor telemetry\n")
    result = run(str(path))
    assert result.exit_code == 1
    assert result.stdout == ""
    assert result.stderr == (
        f"Error: {path}: no telemetry cue could be parsed (first problem: line 1: no cue in the "
        "file (a cue starts with a number line, then a '-->' timecode or a date line), only "
        "lines like 'these are not subtitles')\n")
