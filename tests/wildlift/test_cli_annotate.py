"""``wildlift edit ...`` and ``wildlift history`` through click's runner."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from support.holder import holding

from wildlift import service as store_service
from wildlift.cli import main
from wildlift.events import BoxesFitted, video_stream


def run(*args: str, code: int = 0):
    result = CliRunner().invoke(main, list(args), catch_exceptions=False)
    assert result.exit_code == code, (result.stdout, result.stderr)
    return result


@pytest.fixture
def store(tmp_path):
    path = tmp_path / "s"
    store_service.init_store(path)
    fitted = BoxesFitted(video_id="v", run_id="f", track_run_id="t", track_id=1, up="none",
                         boxes=[{"frame": f, "center": [float(f), 0.0, 0.0],
                                 "dims": [2.0, 1.0, 1.0], "quat": [1.0, 0, 0, 0],
                                 "heading_confidence": 0.5, "n_points": 50} for f in range(10)])
    with store_service.open_store(path) as opened:
        opened.append(video_stream("v"), [fitted.to_new_event(actor="pipeline:fit@0")])
    return str(path)


def _fit_track_7(store, frames):
    """A second tracker track, 7, fitted at ``frames``, 5 units beside track 1."""
    other = BoxesFitted(video_id="v", run_id="f", track_run_id="t", track_id=7, up="none",
                        boxes=[{"frame": f, "center": [f, 5.0, 0.0], "dims": [2.0, 1.0, 1.0],
                                "quat": [1.0, 0, 0, 0], "heading_confidence": 0.5,
                                "n_points": 50} for f in frames])
    with store_service.open_store(store) as opened:
        opened.append(video_stream("v"), [other.to_new_event(actor="pipeline:fit@0")])


def _box(store, frame):
    out = run("query", "--store", store, "--format", "json",
              f"SELECT * FROM boxes WHERE track_id = 1 AND frame = {frame}").stdout
    return json.loads(out)[0]


def test_edits_through_the_cli(store):
    assert run("edit", "set-box", "--store", store, "v", "1", "2", "--center", "9,9,9",
               "--quat", "0,0,0,1").stdout.strip() == "track:v:1: now at version 1"
    box = _box(store, 2)
    assert (box["cx"], box["qz"], box["source"]) == (9.0, 1.0, "edited")
    run("edit", "keyframe", "--store", store, "v", "1", "2", "--mode", "full")
    run("edit", "keyframe", "--store", store, "v", "1", "6")
    assert _box(store, 4)["source"] == "interpolated"
    run("edit", "keyframe", "--store", store, "v", "1", "6", "--unset")
    assert _box(store, 4)["source"] == "auto"
    run("edit", "faces", "--store", store, "v", "1", "3", "--front", "-x", "--top", "+z",
        "--left", "-y")
    run("edit", "accept", "--store", store, "v", "1", "3")
    run("edit", "reject", "--store", store, "v", "1", "4")
    assert (_box(store, 3)["reviewed"], _box(store, 4)["reviewed"]) == ("accepted", "rejected")
    run("edit", "copy", "--store", store, "v", "1", "5", "--from", "prev")
    assert _box(store, 5)["source"] == "copied"
    lines = run("history", "--store", store, "--track", "1").stdout.strip().splitlines()
    assert [json.loads(line)["event_type"] for line in lines] == [
        "BoxSet", "KeyframeSet", "KeyframeSet", "KeyframeSet", "FacesLabelled", "BoxReviewed",
        "BoxReviewed", "BoxSet"]


def test_refused_edits_are_one_line_and_write_nothing(store):
    run("edit", "set-box", "--store", store, "v", "1", "2", "--dims", "3,1,1",
        "--this-frame-only")
    result = run("edit", "set-box", "--store", store, "v", "1", "2", "--dims", "4,1,1",
                 "--expected-version", "0", code=1)
    assert "version" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert _box(store, 2)["l"] == 3.0
    result = run("edit", "keyframe", "--store", store, "v", "7", "2", code=1)
    assert "no boxes for track 7" in result.stderr
    result = run("edit", "faces", "--store", store, "v", "1", "2", "--front", "+x", "--top",
                 "+x", "--left", "+y", code=1)
    assert len(result.stderr.strip().splitlines()) == 1
    usage = run("edit", "set-box", "--store", store, "v", "1", "2", "--center", "1,2", code=2)
    assert "has 2 numbers, not 3" in usage.stderr
    assert len(run("history", "--store", store).stdout.strip().splitlines()) == 1


def test_split_names_the_new_track_and_merge_refuses_shared_frames(store):
    out = run("edit", "split", "--store", store, "v", "1", "6").stdout.strip()
    assert out == "track:v:1: now at version 1; frames 6 on are track 2"
    run("edit", "merge", "--store", store, "v", "1", "2")  # back together: no shared frame
    _fit_track_7(store, range(8, 13))
    result = run("edit", "merge", "--store", store, "v", "1", "7", code=1)
    assert result.stderr.strip().splitlines() == [
        "Error: tracks 1 and 7 both have a box at 2 frames (8-9): two boxes in one frame are "
        "two animals. Say whose box joins the merged track there (--prefer 1 or --prefer 7; "
        "the other stays on track 7), or reject the wrong boxes first"]
    result = run("edit", "merge", "--store", store, "v", "1", "7", "--prefer", "3", code=1)
    assert "give one of the two tracks, 1 or 7" in result.stderr
    run("edit", "merge", "--store", store, "v", "1", "7", "--prefer", "7")
    rows = json.loads(run("query", "--store", store, "--format", "json",
                          "SELECT track_id, frame, cy FROM boxes ORDER BY frame, cy").stdout)
    assert [(r["track_id"], r["frame"], r["cy"]) for r in rows] == [
        *((1, f, 0.0) for f in range(8)), (7, 8, 0.0), (1, 8, 5.0), (7, 9, 0.0), (1, 9, 5.0),
        *((1, f, 5.0) for f in range(10, 13))]


def _spans(store):
    rows = json.loads(run("query", "--store", store, "--format", "json",
                          "SELECT track_id, min(frame) AS a, max(frame) AS b, count(*) AS n "
                          "FROM boxes GROUP BY 1 ORDER BY 1").stdout)
    return [(r["track_id"], r["a"], r["b"], r["n"]) for r in rows]


def test_undo_of_a_merge_parts_the_tracks_again_where_one_followed_the_other(store):
    run("edit", "split", "--store", store, "v", "1", "6")
    run("edit", "keyframe", "--store", store, "v", "2", "8", "--mode", "full")
    run("edit", "merge", "--store", store, "v", "1", "2")
    assert _spans(store) == [(1, 0, 9, 10)]
    assert run("edit", "undo", "--store", store, "v", "1").stdout.strip() == \
        "track:v:1: now at version 3"
    assert _spans(store) == [(1, 0, 5, 6), (2, 6, 9, 4)]  # track 2 has its id back
    keyframes = json.loads(run("query", "--store", store, "--format", "json",
                               "SELECT track_id, frame FROM boxes WHERE keyframe = 'full'"
                               ).stdout)
    assert keyframes == [{"track_id": 2, "frame": 8}]  # and its keyframe
    history = run("history", "--store", store, "--track", "1").stdout.strip().splitlines()
    assert [json.loads(h)["event_type"] for h in history][-2:] == ["TracksMerged", "TrackSplit"]
    # Tracks that overlap in time have no one frame to part them at.
    _fit_track_7(store, range(3, 5))
    run("edit", "merge", "--store", store, "v", "2", "7")  # 7 (3-4) ends before 2 (6-9)
    result = run("edit", "undo", "--store", store, "v", "2", code=1)
    assert "did not begin after track 2 ended" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_edits_go_through_the_process_that_holds_the_store(store):
    setup = f"""
        from pathlib import Path
        from wildlift.session import Session
        held = Session.hold(Path({store!r}))
        held.__enter__()
    """
    with holding(setup, "held.__exit__(None, None, None)") as holder:
        manifest = Path(store) / "views" / "manifest.json"
        deadline = time.monotonic() + 30
        while not manifest.exists() and time.monotonic() < deadline:
            time.sleep(0.1)  # the holder's first snapshot, which the edit reads
        out = run("edit", "accept", "--store", store, "v", "1", "3").stdout.strip()
        assert out == (f"track:v:1: now at version 1 (applied by process {holder.pid}, which "
                       "holds the store)")
        # The next edit reads the first one from the snapshot: no conflict with it.
        out = run("edit", "accept", "--store", store, "v", "1", "5").stdout.strip()
        assert out.startswith("track:v:1: now at version 2 (applied by process")
        # An edit made on a version the track has moved past is refused, in one line.
        result = run("edit", "reject", "--store", store, "v", "1", "4",
                     "--expected-version", "0", code=1)
        assert result.stderr.startswith(f"Error: process {holder.pid}, which holds the store, "
                                        "refused it (stream 'track:v:1' is at version 2")
        assert len(result.stderr.strip().splitlines()) == 1
    assert [_box(store, f)["reviewed"] for f in (3, 4, 5)] == ["accepted", None, "accepted"]
    assert len(list((Path(store) / "inbox" / "rejected").glob("*.parquet"))) == 1


def test_an_unknown_video_or_track_is_named_not_sent_to_fit(store):
    result = run("edit", "accept", "--store", store, "nosuch", "3", "4", code=1)
    assert result.stderr.strip() == ("Error: video 'nosuch' is not in the store (it has no "
                                     "videos yet)")
    result = run("edit", "accept", "--store", store, "v", "3", "4", code=1)
    assert result.stderr.strip() == "Error: video 'v' has no boxes for track 3; its tracks are 1"
    result = run("history", "--store", store, "--video", "nosuch", code=1)
    assert "video 'nosuch' is not in the store" in result.stderr
    result = run("history", "--store", store, "--video", "v", "--track", "9", code=1)
    assert "no boxes for track 9" in result.stderr
    assert run("history", "--store", store, "--video", "v").stdout == ""  # known, no edits yet


def test_a_split_past_the_tracks_last_box_is_refused(store):
    result = run("edit", "split", "--store", store, "v", "1", "10", code=1)
    assert result.stderr.strip() == "Error: track 1 ends at frame 9; split at or before it"
    assert run("history", "--store", store, "--video", "v").stdout == ""
    assert "frames 9 on are track 2" in run("edit", "split", "--store", store, "v", "1",
                                             "9").stdout


def test_new_dims_apply_to_the_whole_track_unless_this_frame_only(store):
    out = run("edit", "set-box", "--store", store, "v", "1", "2", "--dims", "3,1,1").stdout
    assert out.strip() == "track:v:1: now at version 2"  # the box and the track's size
    assert {_box(store, f)["l"] for f in range(10)} == {3.0}
    assert _box(store, 7)["source"] == "auto"
    run("edit", "undo", "--store", store, "v", "1")  # the box and the size, together
    assert {_box(store, f)["l"] for f in range(10)} == {2.0}
    run("edit", "set-box", "--store", store, "v", "1", "4", "--dims", "1,1,1",
        "--this-frame-only")
    assert (_box(store, 4)["l"], _box(store, 5)["l"]) == (1.0, 2.0)
    lines = run("history", "--store", store, "--track", "1").stdout.strip().splitlines()
    assert [json.loads(line)["event_type"] for line in lines] == [
        "BoxSet", "TrackDimsSet", "BoxSet", "TrackDimsSet", "BoxSet"]


def test_undo_compensates_the_tracks_last_edit_and_refuses_what_it_cannot(store):
    run("edit", "set-box", "--store", store, "v", "1", "2", "--dims", "3,1,1",
        "--this-frame-only")
    run("edit", "set-box", "--store", store, "v", "1", "2", "--dims", "5,1,1",
        "--this-frame-only")
    assert run("edit", "undo", "--store", store, "v", "1").stdout.strip() == \
        "track:v:1: now at version 3"
    assert _box(store, 2)["l"] == 3.0  # back to the first edit's box, not the fit's
    run("edit", "propagate", "--store", store, "v", "1", "--from-frame", "2")
    assert _box(store, 7)["l"] == 3.0
    run("edit", "undo", "--store", store, "v", "1")  # the whole propagate, in one batch
    assert (_box(store, 7)["l"], _box(store, 2)["l"]) == (2.0, 3.0)
    run("edit", "split", "--store", store, "v", "1", "5")
    result = run("edit", "undo", "--store", store, "v", "1", code=1)
    assert "cannot be compensated" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    result = run("edit", "undo", "--store", store, "v", "9", code=1)
    assert "no boxes for track 9" in result.stderr
    history = run("history", "--store", store, "--track", "1", "--frame", "2").stdout
    assert [json.loads(line)["event_type"] for line in history.strip().splitlines()] == [
        "BoxSet", "BoxSet", "BoxSet", "BoxSet", "BoxSet"]


def test_a_wrong_fit_option_is_one_line_and_writes_nothing(store):
    before = run("query", "--store", store, "SELECT count(*) AS n FROM events").stdout
    result = run("fit", "--store", store, "v", "--option", "colour=red", code=1)
    assert result.stderr.strip().startswith("Error: fit option 'colour=red': expected "
                                            "NAME=VALUE with NAME one of ")
    result = run("fit", "--store", store, "v", "--option", "turn_deg=fast", code=1)
    assert result.stderr.strip() == "Error: fit option turn_deg: 'fast' is not a float"
    assert run("query", "--store", store, "SELECT count(*) AS n FROM events").stdout == before
