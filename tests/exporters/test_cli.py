"""`wildlift export ...` and `wildlift replay` through click's runner: the plug-in
commands exist, select what they are told, and fail in one line."""

from __future__ import annotations

import json
import shutil

import pytest
from click.testing import CliRunner

from exporters.source import load_export
from wildlift.annotate import service as annotate
from wildlift.cli import main


def run(*args: str):
    return CliRunner().invoke(main, list(args))


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["kitti", "omni3d", "catalog", "csv", "mot"])
def test_every_format_exports_from_the_command_line(survey, tmp_path, fmt):
    out = tmp_path / fmt
    result = run("export", fmt, "--store", str(survey.store), str(out))
    assert result.exit_code == 0, result.output
    assert "boxes from 1 videos" in result.stdout
    assert any(p.is_file() for p in out.rglob("*"))


@pytest.mark.slow
def test_selection_options_reach_the_export(survey, tmp_path):
    everything = load_export(survey.store).n_boxes
    reviewed = run("export", "mot", "--store", str(survey.store), str(tmp_path / "r"),
                   "--only-reviewed")
    assert reviewed.exit_code == 0 and reviewed.stdout.startswith("2 boxes"), reviewed.output
    where = run("export", "mot", "--store", str(survey.store), str(tmp_path / "w"),
                "--where", "fv.face = 'top' AND fv.visible")
    assert where.exit_code == 0, where.output
    assert 0 < int(where.stdout.split()[0]) <= everything


@pytest.mark.slow
def test_bad_requests_fail_in_one_line(survey, tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "old.txt").write_text("x")
    cases = [
        (["export", "kitti", "--store", str(survey.store), str(tmp_path / "full")],
         "not an empty folder"),
        (["export", "csv", "--store", str(survey.store), str(tmp_path / "a"), "--video",
          "nope"], "not in the store"),
        (["export", "csv", "--store", str(survey.store), str(tmp_path / "b"), "--where",
          "1 = 1; DROP TABLE boxes"], "one SQL predicate"),
        (["export", "csv", "--store", str(survey.store), str(tmp_path / "c"), "--reference",
          "zebra=big"], "SPECIES=METRES"),
        (["export", "kitti", "--store", str(survey.store), str(tmp_path / "d"), "--where",
          "b.frame < 0"], "nothing to export: no box matches the selection"),
        (["export", "mot", "--store", str(survey.store), str(tmp_path / "e"), "--where",
          "b.frame < 0"], "nothing was written"),
        (["export", "omni3d", "--store", str(survey.store), str(tmp_path / "f"), "--units",
          "furlongs"], "expected one of auto, metres, reconstruction"),
    ]
    for args, message in cases:
        result = run(*args)
        assert result.exit_code == 1, (args, result.output)
        assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    for folder in "adef":
        assert not (tmp_path / folder).exists() or not any((tmp_path / folder).iterdir())


@pytest.mark.slow
def test_training_exports_say_what_they_did_with_animals_not_exported(survey, tmp_path):
    kitti = run("export", "kitti", "--store", str(survey.store), str(tmp_path / "k"),
                "--only-reviewed")
    assert kitti.exit_code == 0, kitti.output
    assert kitti.stdout.startswith("2 boxes from 1 videos")  # DontCare lines are no boxes
    assert "; 12 DontCare regions for animals not exported" in kitti.stdout
    omni3d = run("export", "omni3d", "--store", str(survey.store), str(tmp_path / "o"),
                 "--where", "b.frame IN (1, 3) AND NOT (b.frame = 3 AND b.track_id = 2)",
                 "--unlabelled", "skip-frame")
    assert omni3d.exit_code == 0, omni3d.output
    assert omni3d.stdout.startswith("6 boxes from 1 videos")
    assert "; 1 frames left out for animals not exported" in omni3d.stdout
    dataset = json.loads((tmp_path / "o" / "Omni3D_WildLIFT_train.json").read_text())
    assert len(dataset["images"]) == 1 and len(dataset["annotations"]) == 6


@pytest.mark.slow
def test_catalog_takes_the_selection_options(survey, tmp_path):
    where = "fv.face = 'left' AND fv.grade = 'A'"
    result = run("export", "catalog", "--store", str(survey.store), str(tmp_path / "c"),
                 "--where", where, "--video", "herd")
    assert result.exit_code == 0, result.output
    n = load_export(survey.store, where=where).n_boxes
    assert result.stdout.startswith(f"{n} boxes from 1 videos")
    assert "only the selected boxes' rows" in result.stdout
    selection = json.loads((tmp_path / "c" / "catalog.json").read_text())["selection"]
    assert (selection["where"], selection["filtered"], selection["videos"]) == (where, True,
                                                                                ["herd"])
    reviewed = run("export", "catalog", "--store", str(survey.store), str(tmp_path / "r"),
                   "--only-reviewed")
    assert reviewed.exit_code == 0 and reviewed.stdout.startswith("2 boxes"), reviewed.output


@pytest.mark.slow
def test_bad_selections_write_nothing(survey, tmp_path):
    cases = [
        (["export", "kitti", "--store", str(survey.store), str(tmp_path / "k"),
          "--unlabelled", "sometimes"], "--unlabelled 'sometimes'"),
        (["export", "omni3d", "--store", str(survey.store), str(tmp_path / "o"),
          "--unlabelled", ""], "expected one of ignore, skip-frame"),
        (["export", "catalog", "--store", str(survey.store), str(tmp_path / "c"),
          "--where", "b.no_such_column = 1"], "no_such_column"),
        (["export", "catalog", "--store", str(survey.store), str(tmp_path / "d"),
          "--where", "1 = 1; DROP TABLE boxes"], "one SQL predicate"),
    ]
    for args, message in cases:
        result = run(*args)
        assert result.exit_code == 1, (args, result.output)
        assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
        assert not (tmp_path / args[4]).exists(), args


@pytest.mark.slow
def test_replay_writes_a_recording(survey, tmp_path):
    result = run("replay", "--store", str(survey.store), str(tmp_path / "survey.rrd"))
    assert result.exit_code == 0, result.output
    assert (tmp_path / "survey.rrd").stat().st_size > 10_000


@pytest.mark.slow
def test_an_export_says_when_its_viewpoint_views_are_older_than_the_boxes(survey, tmp_path):
    store = tmp_path / "store"
    shutil.copytree(survey.store, store)
    fresh = run("export", "csv", "--store", str(store), str(tmp_path / "a"))
    assert fresh.exit_code == 0 and fresh.stderr == "", fresh.output
    track, frame = survey.accepted
    annotate.review(store, "herd", track, frame, "rejected")
    for fmt in ("csv", "kitti", "catalog"):
        stale = run("export", fmt, "--store", str(store), str(tmp_path / f"b-{fmt}"))
        assert stale.exit_code == 0, stale.output
        assert stale.stderr.startswith("note: the viewpoint views of video 'herd' are from "
                                       "before its boxes changed"), (fmt, stale.stderr)
    mot = run("export", "mot", "--store", str(store), str(tmp_path / "c"))
    assert mot.exit_code == 0 and mot.stderr == ""  # MOT reads no viewpoint view


@pytest.mark.slow
def test_lengths_are_metres_where_the_telemetry_gave_a_scale(survey, tmp_path):
    scale = load_export(survey.store).videos[0].metres_per_unit
    assert scale is not None  # the survey was ingested with its SRT
    result = run("export", "kitti", "--store", str(survey.store), str(tmp_path / "k"))
    assert result.exit_code == 0 and "in metres" in result.stdout, result.output
    result = run("export", "omni3d", "--store", str(survey.store), str(tmp_path / "o"),
                 "--units", "reconstruction")
    assert result.exit_code == 0 and "in reconstruction units" in result.stdout
    (dataset,) = (tmp_path / "o").glob("*.json")
    assert "reconstruction units" in json.loads(dataset.read_text())["info"]["source"]
    # The CSV's metre columns come from the telemetry unless --reference says otherwise.
    result = run("export", "csv", "--store", str(survey.store), str(tmp_path / "c"))
    header, first = (tmp_path / "c" / "trajectories.csv").read_text().splitlines()[:2]
    row = dict(zip(header.split(","), first.split(","), strict=True))
    assert float(row["l_m"]) == pytest.approx(float(row["l"]) * scale, rel=1e-5)
