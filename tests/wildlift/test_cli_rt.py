"""``wildlift ingest | reconstruct | segment | track`` through click's runner."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from wildlift.cli import main
from wildlift.sim import simulate


def run(*args: str, code: int = 0):
    result = CliRunner().invoke(main, list(args), catch_exceptions=False)
    assert result.exit_code == code, (result.stdout, result.stderr)
    return result


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight") / "f"
    simulate(out, "zebra-crossing", 1, frames=8, size=(160, 96))
    return out


def test_the_stage_runs_command_by_command(tmp_path, flight):
    store = str(tmp_path / "s")
    run("store", "init", "--store", store)
    out = run("ingest", "--store", store, str(flight / "video.mp4"), "--telemetry",
              str(flight / "video.SRT"), "--prompt", "zebra", "--video-id", "z").stdout
    assert out.startswith("z: ingest run ") and "8 frames, 8 cues, 8 matched" in out
    run("reconstruct", "--store", store, "z", "--backend", "synthetic", "--input", str(flight))
    out = run("segment", "--store", store, "z", "--backend", "precomputed", "--input",
              str(flight / "gsam2")).stdout
    assert "8 frames" in out and "detections" in out
    out = run("track", "--store", store, "z", "--scale-mode", "normalised").stdout
    assert "tracks" in out and len(out.strip().splitlines()) == 1
    rows = run("query", "--store", store, "--format", "json",
               "SELECT count(*) AS n FROM tracklets").stdout
    assert json.loads(rows)[0]["n"] >= 2


def test_telemetry_without_cues_is_one_line_and_writes_nothing(tmp_path, flight):
    store = str(tmp_path / "s")
    run("store", "init", "--store", store)
    junk = tmp_path / "junk.SRT"
    junk.write_text("not telemetry at all\n")
    result = run("ingest", "--store", store, str(flight / "video.mp4"), "--telemetry", str(junk),
                 code=1)
    assert len(result.stderr.strip().splitlines()) == 1 and "junk.SRT" in result.stderr
    rows = run("query", "--store", store, "--format", "json",
               "SELECT count(*) AS n FROM videos").stdout
    assert json.loads(rows)[0]["n"] == 0


@pytest.mark.parametrize("args, message", [
    (["track", "ghost"], "not in the store"),
    (["reconstruct", "ghost", "--backend", "precomputed"], "needs --input"),
    (["segment", "ghost", "--backend", "synthetic", "--input", "/nonexistent"], "scene.json"),
])
def test_bad_requests_are_one_line_errors(tmp_path, args, message):
    store = str(tmp_path / "s")
    run("store", "init", "--store", store)
    result = run(args[0], "--store", store, *args[1:], code=1)
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_unknown_backends_are_usage_errors(tmp_path):
    result = run("reconstruct", "--store", str(tmp_path), "v", "--backend", "colmap", code=2)
    assert "colmap" in result.stderr
