"""``wildlift sim`` through click's runner: the folder it writes, determinism, errors."""

from __future__ import annotations

import hashlib

import cv2
import pytest
from click.testing import CliRunner

from wildlift.cli import main
from wildlift.sim import SCENARIOS

FRAMES = 4
SIZE = (160, 96)


def sim(out_dir, *options: str, ok: bool = True):
    args = ["sim", str(out_dir), "--frames", str(FRAMES), "--size", "{}x{}".format(*SIZE)]
    result = CliRunner().invoke(main, [*args, *options], catch_exceptions=False)
    if ok:
        assert result.exit_code == 0, result.output
    return result


def digests(folder) -> dict[str, str]:
    return {
        str(path.relative_to(folder)): hashlib.sha256(path.read_bytes()).hexdigest()
        for path in sorted(folder.rglob("*"))
        if path.is_file()
    }


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """One small flight shared by the read-only tests: (folder, runner result)."""
    out = tmp_path_factory.mktemp("sim") / "flight"
    return out, sim(out, "--seed", "5")


def test_writes_the_flight_and_prints_one_summary_line(flight):
    out, result = flight
    assert result.stdout.count("\n") == 1
    assert result.stdout.startswith(f"{out}: mixed seed 5, {FRAMES} frames 160x96")
    assert result.stderr == ""

    video = cv2.VideoCapture(str(out / "video.mp4"))
    shapes = []
    while True:
        ok, image = video.read()
        if not ok:
            break
        shapes.append(image.shape)
    video.release()
    assert shapes == [(SIZE[1], SIZE[0], 3)] * FRAMES

    assert (out / "video.SRT").read_text().count(" --> ") == FRAMES
    assert (out / "scene.json").is_file()
    tables = {p.stem for p in (out / "ground_truth").glob("*.parquet")}
    assert {"cameras", "animals", "masks", "detections"} <= tables
    assert len(list((out / "ground_truth" / "depth").glob("*.npy"))) == FRAMES
    assert len(list((out / "cut3r" / "camera").glob("*.npz"))) == FRAMES
    assert len(list((out / "gsam2").glob("*_results.json"))) == FRAMES


def test_same_seed_same_bytes_other_seed_other_video(flight, tmp_path):
    out, _ = flight
    sim(tmp_path / "again", "--seed", "5")
    assert digests(tmp_path / "again") == digests(out)
    sim(tmp_path / "other", "--seed", "6")
    other = digests(tmp_path / "other")
    assert other["video.mp4"] != digests(out)["video.mp4"]


def test_no_dense_skips_depth_and_instance_maps(tmp_path):
    sim(tmp_path / "light", "--no-dense", "--scenario", "zebra-crossing")
    assert (tmp_path / "light" / "ground_truth" / "cameras.parquet").is_file()
    assert not (tmp_path / "light" / "ground_truth" / "depth").exists()
    assert not (tmp_path / "light" / "ground_truth" / "instances").exists()


def test_refuses_a_folder_that_is_not_empty(tmp_path):
    (tmp_path / "notes.txt").write_text("keep me")
    result = sim(tmp_path, ok=False)
    assert result.exit_code == 1
    assert result.stdout == ""
    assert result.stderr.count("\n") == 1
    assert result.stderr.startswith(f"Error: {tmp_path}: exists and is not an empty folder")
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]
    assert (tmp_path / "notes.txt").read_text() == "keep me"


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--size", "wide"], "Invalid value for '--size'"),
        (["--size", "160x"], "Invalid value for '--size'"),
        (["--scenario", "lion-pride"], "Invalid value for '--scenario'"),
    ],
)
def test_bad_options_are_usage_errors(tmp_path, options, message):
    result = sim(tmp_path / "out", *options, ok=False)
    assert result.exit_code == 2
    assert message in result.stderr
    assert not (tmp_path / "out").exists()


def test_list_names_every_scenario_with_its_defaults():
    result = CliRunner().invoke(main, ["sim", "--list"])
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert len(SCENARIOS) == 6
    assert [line.split()[0] for line in lines] == list(SCENARIOS)
    assert "120 frames @ 7.5 fps" in lines[0]
    assert SCENARIOS["mixed"].description in lines[-1]


def test_the_reconstruction_preset_is_recorded_and_followed(flight, tmp_path):
    import json

    from wildlift.rt.backends.synthetic import SyntheticReconstruction
    from wildlift.sim import PRESETS

    out, result = flight
    assert "realistic reconstruction" in result.stdout
    assert json.loads((out / "scene.json").read_text())["reconstruction"]["preset"] == "realistic"
    assert SyntheticReconstruction(out).settings == PRESETS["realistic"]
    result = sim(tmp_path / "harsh", "--reconstruction", "harsh")
    scene = json.loads((tmp_path / "harsh" / "scene.json").read_text())
    assert scene["reconstruction"]["preset"] == "harsh"
    # The synthetic backend of `wildlift run` emulates the flight's own preset.
    assert SyntheticReconstruction(tmp_path / "harsh").settings == PRESETS["harsh"]
    # A flight from before the presets (no preset recorded) was made with harsh settings.
    del scene["reconstruction"]["preset"]
    (tmp_path / "harsh" / "scene.json").write_text(json.dumps(scene))
    assert SyntheticReconstruction(tmp_path / "harsh").settings == PRESETS["harsh"]
    bad = sim(tmp_path / "bad", "--reconstruction", "soft", ok=False)
    assert bad.exit_code == 2 and "'soft' is not one of" in bad.output
