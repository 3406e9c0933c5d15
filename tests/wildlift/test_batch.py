"""``wildlift.batch`` and ``wildlift batch``: a manifest of videos run in parallel worker
stores, imported into one store, resumed on a rerun."""

from __future__ import annotations

import shutil
import sys

import pytest
from click.testing import CliRunner

from wildlift import service
from wildlift.batch import read_manifest, run_batch
from wildlift.cli.batch_commands import batch
from wildlift.errors import InputError
from wildlift.pipeline import STAGES, run_video
from wildlift.sim import simulate

HEADER = "path,telemetry,prompt,video_id,reconstruct_input,segment_input,seed\n"


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """Two simulated flights and a broken video, and a manifest naming the three."""
    root = tmp_path_factory.mktemp("flights")
    for seed in (0, 1):
        simulate(root / f"f{seed}", "zebra-crossing", seed, frames=10, size=(256, 144))
    (root / "broken.mp4").write_text("this is not a video\n")
    manifest = root / "survey.csv"
    manifest.write_text(HEADER
                        + "f0/video.mp4,f0/video.SRT,zebra,z0,f0,f0,0\n"
                        + "f1/video.mp4,f1/video.SRT,zebra;giraffe,z1,f1,f1,1\n"
                        + "broken.mp4,,zebra,bad,f0,f0,\n")
    return root, manifest


@pytest.fixture(scope="module")
def first(tmp_path_factory, flights):
    """The manifest run once into a new store, and its report."""
    store = tmp_path_factory.mktemp("batch") / "s"
    return store, run_batch(flights[1], store, engine="local", workers=2)


def _rows(store, sql: str) -> list[dict]:
    with service.open_for_reading(store) as opened:
        return opened.query(sql).to_pylist()


def _head(store) -> int:
    with service.open_for_reading(store) as opened:
        return opened.head_position()


def _copy(first, tmp_path):
    store = tmp_path / "s"
    shutil.copytree(first[0], store)
    return store


# --- the manifest --------------------------------------------------------------------------


def test_manifest_rows_resolve_paths_against_its_folder(tmp_path):
    manifest = tmp_path / "m.csv"
    manifest.write_text("path,prompt,fps,seed,segment\n"
                        " a/clip 1.MP4 , zebra; giraffe ,2.5,7,\n"
                        "/abs/b.mp4,rhino,,,synthetic\n")
    a, b = read_manifest(manifest)
    assert a.path == tmp_path / "a" / "clip 1.MP4"
    assert a.prompt == ("zebra", "giraffe")
    assert (a.video_id, a.fps, a.seed, a.row) == ("clip-1", 2.5, 7, 1)
    assert (b.path.as_posix(), b.video_id, b.fps, b.seed, b.reconstruct) == (
        "/abs/b.mp4", "b", None, 0, "synthetic")
    assert not a.uses_model


@pytest.mark.parametrize(("text", "message"), [
    ("path,species\nv.mp4,zebra\n", "no 'prompt' column"),
    ("video,prompt\nv.mp4,zebra\n", "no 'path' column"),
    ("path,prompt,seed\nv.mp4,zebra,1\nw.mp4,zebra,one\n", "row 2: seed 'one' is not an integer"),
    ("path,prompt,fps\nv.mp4,zebra,-3\n", "row 1: fps '-3' is not a number above 0"),
    ("path,prompt\nv.mp4,\n", "row 1: no prompt"),
    ("path,prompt\n,zebra\n", "row 1: no path"),
    ("path,prompt\na/v.mp4,zebra\nb/v.mp4,zebra\n", "row 2: video id 'v' is also row 1's"),
    ("path,prompt,segment\nv.mp4,zebra,sam\n", "row 1: segment 'sam' is not one of"),
    ("path,prompt,reconstruct\nv.mp4,zebra,precomputed\n", "needs reconstruct_input"),
    ("path,prompt,colour\nv.mp4,zebra,red\n", "unknown column 'colour'"),
    ("path,prompt\nv.mp4,zebra,extra\n", "row 1: more fields than the header"),
    ("", "empty manifest"),
])
def test_a_malformed_manifest_is_one_line_naming_the_row(tmp_path, text, message):
    manifest = tmp_path / "m.csv"
    manifest.write_text(text)
    with pytest.raises(InputError, match=message) as caught:
        read_manifest(manifest)
    assert "\n" not in str(caught.value)


# --- the batch -----------------------------------------------------------------------------


@pytest.mark.slow
def test_good_videos_land_in_the_store_and_the_broken_one_is_reported(first):
    store, report = first
    assert [o.video_id for o in report.outcomes] == ["z0", "z1", "bad"]
    z0, z1, bad = report.outcomes
    for good in (z0, z1):
        assert (good.status, good.error) == ("ok", "")
        assert good.ran == list(STAGES)
        assert good.imported > 0
    assert bad.status == "failed" and [o.video_id for o in report.failed] == ["bad"]
    assert "broken.mp4" in bad.error and "\n" not in bad.error
    boxes = {r["video_id"]: r["n"] for r in _rows(
        store, "SELECT video_id, count(*) AS n FROM boxes GROUP BY 1")}
    faces = {r["video_id"]: r["n"] for r in _rows(
        store, "SELECT video_id, count(*) AS n FROM face_visibility GROUP BY 1")}
    assert set(boxes) == set(faces) == {"z0", "z1"}
    assert min(boxes.values()) > 0 and min(faces.values()) > 0
    assert _rows(store, "SELECT species_prompt AS p FROM videos WHERE video_id = 'z1'")[0][
        "p"] == "zebra, giraffe"
    with service.open_store(store) as opened:
        verified = opened.verify()
    assert verified.ok, verified
    assert not list((store.parent).glob(".s-batch-*")), "the scratch stores are removed"


@pytest.mark.slow
def test_an_imported_video_reads_as_if_it_had_run_in_the_store(first, flights, tmp_path):
    """Same boxes and visibility as run_video into a store of its own, and the viewpoint
    run's log position points at the imported fit, not at the worker's."""
    store, _ = first
    root, _ = flights
    direct = tmp_path / "direct"
    run_video(direct, root / "f0" / "video.mp4", prompt=["zebra"],
              telemetry=root / "f0" / "video.SRT", video_id="z0",
              reconstruct_options={"input_dir": root / "f0", "seed": 0},
              segment_options={"input_dir": root / "f0", "seed": 0})
    for sql in ("SELECT * EXCLUDE (last_position) FROM boxes WHERE video_id = 'z0' "
                "ORDER BY track_id, frame",
                "SELECT * EXCLUDE (run_id) FROM face_visibility WHERE video_id = 'z0' "
                "ORDER BY track_id, frame, face"):
        assert _rows(store, sql) == _rows(direct, sql)
    for where in (store, direct):
        run = _rows(where, "SELECT as_of_position AS p FROM viewpoint_runs "
                    "WHERE video_id = 'z0'")[0]["p"]
        fit = _rows(where, "SELECT max(global_position) AS p FROM events WHERE "
                    "event_type = 'FittingRan' AND stream_id = 'video:z0'")[0]["p"]
        assert fit <= run < _rows(where, "SELECT max(global_position) AS p FROM events "
                                  "WHERE stream_id = 'video:z0'")[0]["p"]


@pytest.mark.slow
def test_a_rerun_resumes_and_runs_nothing_again(first, flights, tmp_path):
    store = _copy(first, tmp_path)
    head = _head(store)
    report = run_batch(flights[1], store, engine="local", workers=2)
    z0, z1, bad = report.outcomes
    for good in (z0, z1):
        assert good.status == "ok"
        assert good.stages == dict.fromkeys(STAGES, "skipped")
        assert good.imported == 0
    assert bad.status == "failed"
    assert _head(store) == head


@pytest.mark.slow
def test_the_command_prints_the_table_and_exits_1_for_the_broken_row(first, flights,
                                                                     tmp_path):
    store = _copy(first, tmp_path)
    result = CliRunner().invoke(batch, ["--store", str(store), str(flights[1]),
                                        "--workers", "2"])
    assert result.exit_code == 1, result.output
    assert "2/3 ok" in result.output
    for text in ("z0", "z1", "bad", "all skipped", "failed", "OpenCV"):
        assert text in result.output


def test_the_command_reports_a_bad_manifest_in_one_line(tmp_path):
    manifest = tmp_path / "m.csv"
    manifest.write_text("path\nv.mp4\n")
    result = CliRunner().invoke(batch, ["--store", str(tmp_path / "s"), str(manifest)])
    assert result.exit_code == 1
    assert result.output.strip().splitlines() == [f"Error: {manifest}: no 'prompt' column "
                                                  "(the header has path)"]


def test_help_has_an_example():
    result = CliRunner().invoke(batch, ["--help"])
    assert result.exit_code == 0 and "Example:" in result.output
    assert "wildlift batch --store ./survey" in result.output


@pytest.mark.slow
def test_the_ray_engine_without_ray_says_what_to_install(flights, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(InputError, match=r"install the ray extra: pip install -e '\.\[ray\]'"):
        run_batch(flights[1], tmp_path / "s", engine="ray", workers=1)


@pytest.mark.slow
def test_the_ray_engine_runs_the_same_per_video_function(flights, tmp_path):
    pytest.importorskip("ray")
    root = flights[0]
    manifest = root / "ray.csv"
    manifest.write_text(HEADER + "f0/video.mp4,f0/video.SRT,zebra,r0,f0,f0,0\n"
                        + "broken.mp4,,zebra,rbad,f0,f0,\n")
    store = tmp_path / "s"
    report = run_batch(manifest, store, engine="ray", workers=2)
    assert [o.status for o in report.outcomes] == ["ok", "failed"]
    assert _rows(store, "SELECT count(*) AS n FROM boxes WHERE video_id = 'r0'")[0]["n"] > 0
