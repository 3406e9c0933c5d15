"""The viewpoint views say when they are older than the boxes they were computed from, and
the commands that read them say so too."""

from __future__ import annotations

import shutil

import pytest
from click.testing import CliRunner
from support.sim import fitted_store

from wildlift import service as store_service
from wildlift.annotate import service as annotate
from wildlift.cli import main
from wildlift.pipeline import run_video
from wildlift.sim import simulate
from wildlift.viewpoint.service import compute_viewpoints


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    work = tmp_path_factory.mktemp("stale")
    flight, store = work / "flight", work / "store"
    simulate(flight, "zebra-crossing", 2, frames=8, size=(160, 96))
    fitted_store(flight, store, "v")
    compute_viewpoints(store, "v")
    return flight, store


def _copy(scored, tmp_path):
    store = tmp_path / "store"
    shutil.copytree(scored[1], store)
    return store


def _query(store, sql: str) -> list[dict]:
    with store_service.open_for_reading(store) as opened:
        return opened.query(sql).to_pylist()


def _first_box(store) -> tuple[int, int]:
    row = _query(store, "SELECT track_id, frame FROM boxes ORDER BY 1, 2 LIMIT 1")[0]
    return row["track_id"], row["frame"]


def test_an_edit_after_the_run_marks_the_videos_coverage_stale(scored, tmp_path):
    store = _copy(scored, tmp_path)
    assert {r["stale"] for r in _query(store, "SELECT stale FROM coverage")} == {False}
    assert _query(store, "SELECT boxes_changed_at FROM viewpoint_runs") == [
        {"boxes_changed_at": None}]
    track, frame = _first_box(store)
    annotate.review(store, "v", track, frame, "accepted")
    # Every track: an edit of one animal moves the occlusion of the others.
    assert {r["stale"] for r in _query(store, "SELECT stale FROM coverage")} == {True}
    with store_service.open_for_reading(store) as opened:
        head = opened.head_position()
    assert _query(store, "SELECT boxes_changed_at FROM viewpoint_runs") == [
        {"boxes_changed_at": head}]
    compute_viewpoints(store, "v")
    assert {r["stale"] for r in _query(store, "SELECT stale FROM coverage")} == {False}
    # The rebuild from the log gives the same flags.
    with store_service.open_store(store) as opened:
        before = sorted(map(str, opened.query("SELECT * FROM viewpoint_runs").to_pylist()))
        opened.rebuild("viewpoint")
        assert sorted(map(str, opened.query("SELECT * FROM viewpoint_runs").to_pylist())) == (
            before)


def test_query_says_when_a_view_it_read_is_stale(scored, tmp_path):
    store = _copy(scored, tmp_path)

    def query(sql: str):
        result = CliRunner().invoke(main, ["query", "--store", str(store), "--format", "json",
                                           sql], catch_exceptions=False)
        assert result.exit_code == 0, result.stderr
        return result.stderr

    assert query("SELECT * FROM coverage") == ""
    track, frame = _first_box(store)
    annotate.label_faces(store, "v", track, frame, front="-x", top="+z", left="-y")
    note = query("SELECT count(*) FROM face_visibility WHERE face = 'left' AND grade = 'A'")
    assert note.startswith("note: the viewpoint views of video 'v' are from before its boxes "
                           "changed") and f"wildlift viewpoints --store {store} v" in note
    assert len(note.strip().splitlines()) == 1
    assert query("SELECT count(*) FROM boxes") == ""  # not a viewpoint view


@pytest.mark.slow
def test_run_brings_stale_views_up_to_date(scored, tmp_path):
    flight = scored[0]
    store = tmp_path / "store"

    def run():
        return run_video(store, flight / "video.mp4", prompt=["zebra"], video_id="v")

    run()
    track, frame = _first_box(store)
    annotate.review(store, "v", track, frame, "rejected")
    assert {r["stale"] for r in _query(store, "SELECT stale FROM coverage")} == {True}
    assert run().ran == ["viewpoints"]
    assert {r["stale"] for r in _query(store, "SELECT stale FROM coverage")} == {False}
