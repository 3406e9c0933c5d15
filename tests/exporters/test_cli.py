"""`wildlift export ...` and `wildlift replay` through click's runner: the plug-in
commands exist, select what they are told, and fail in one line."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from exporters.source import load_export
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
    ]
    for args, message in cases:
        result = run(*args)
        assert result.exit_code == 1, (args, result.output)
        assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "a").exists() or not any((tmp_path / "a").iterdir())


@pytest.mark.slow
def test_replay_writes_a_recording(survey, tmp_path):
    result = run("replay", "--store", str(survey.store), str(tmp_path / "survey.rrd"))
    assert result.exit_code == 0, result.output
    assert (tmp_path / "survey.rrd").stat().st_size > 10_000
