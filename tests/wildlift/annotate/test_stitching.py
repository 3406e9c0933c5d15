"""The stitching stage on a simulated flight whose detections stop for six frames: the
tracker (told to give up quickly) breaks every animal's track there, and the stitching
must join each piece to its own animal, in the history and undoably."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from wildlift import service as store_service
from wildlift.annotate.service import fit_video, undo
from wildlift.annotate.stitching import stitch_video
from wildlift.errors import InputError
from wildlift.reads import detection_identities
from wildlift.rt import service
from wildlift.rt.backends import reconstruction_backend, segmentation_backend
from wildlift.rt.stitch import StitchConfig
from wildlift.rt.track import TrackerConfig
from wildlift.service import open_for_reading
from wildlift.sim import simulate

GAP = range(18, 24)
QUICK = TrackerConfig(k_miss=2, k_dormant=1)  # no coasting over the gap


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight") / "f"
    simulate(out, "zebra-crossing", 0, frames=30, size=(320, 180))
    gapped = out / "gsam2-gap"
    shutil.copytree(out / "gsam2", gapped)
    for f in GAP:
        path = gapped / f"{f:06d}_results.json"
        page = json.loads(path.read_text())
        path.write_text(json.dumps({**page, "annotations": []}))
    return out


def _store(flight, path, detections: str, *, fit: bool = True, video: Path | None = None):
    store_service.init_store(path)
    service.ingest(path, video or flight / "video.mp4", telemetry=flight / "video.SRT",
                   prompt=["zebra"], video_id="v")
    service.reconstruct(path, "v", reconstruction_backend("synthetic", input_dir=flight))
    service.segment(path, "v", segmentation_backend("precomputed", input_dir=flight / detections))
    service.track_video(path, "v", tracker_config=QUICK)
    if fit:
        fit_video(path, "v")
    return path


def _partition(identities, skip=()):
    groups: dict[int, set] = {}
    for (frame, det), track in identities.items():
        if frame not in skip:
            groups.setdefault(track, set()).add((frame, det))
    return sorted(sorted(g) for g in groups.values())


def _tracks(store) -> int:
    with open_for_reading(store) as opened:
        return opened.query("SELECT count(DISTINCT track_id) AS n FROM boxes").to_pylist()[0]["n"]


@pytest.fixture(scope="module")
def made(flight, tmp_path_factory):
    root = tmp_path_factory.mktemp("stores")
    return _store(flight, root / "whole", "gsam2"), _store(flight, root / "gapped", "gsam2-gap")


@pytest.fixture
def stores(made, tmp_path):
    """The two stores; the gapped one a copy each test may change."""
    whole, gapped = made
    return whole, Path(shutil.copytree(gapped, tmp_path / "gapped"))


def test_each_piece_joins_its_own_animal(stores):
    whole, gapped = stores
    assert _tracks(whole) == 3 and _tracks(gapped) == 6
    dry = stitch_video(gapped, "v", dry_run=True)
    assert len(dry.links) == 3 and _tracks(gapped) == 6  # a dry run appends nothing
    result = stitch_video(gapped, "v")
    assert [(x.kept, x.merged) for x in result.links] == [(x.kept, x.merged) for x in dry.links]
    assert _tracks(gapped) == 3
    assert _partition(detection_identities(gapped, "v")) == \
        _partition(detection_identities(whole, "v"), skip=GAP)
    # The gap and, where a piece's first or last detection has no fitted box, a frame more.
    assert all(len(GAP) + 1 <= x.evidence["gap_frames"] <= len(GAP) + 3 for x in result.links)
    # Each piece's look was read from the video's frames.
    assert all(x.evidence["appearance_change"] >= 0 for x in result.links)


def test_a_video_that_moved_is_stitched_without_appearance(flight, stores, tmp_path):
    _, gapped = stores
    copy = tmp_path / "video.mp4"
    shutil.copy(flight / "video.mp4", copy)
    moved = _store(flight, tmp_path / "moved", "gsam2-gap", video=copy)
    copy.unlink()
    result = stitch_video(moved, "v")
    assert len(result.warnings) == 1 and "has moved" in result.warnings[0]
    assert [x.evidence["appearance_change"] for x in result.links] == [None] * 3
    seen = stitch_video(gapped, "v", dry_run=True)
    assert [(x.kept, x.merged) for x in result.links] == [(x.kept, x.merged) for x in seen.links]


def test_a_link_is_in_the_history_and_undone_like_a_merge(stores):
    _, gapped = stores
    first = stitch_video(gapped, "v").links[0]
    with open_for_reading(gapped) as opened:
        rows = opened.query("SELECT actor, after FROM history WHERE event_type = "
                            "'TracksMerged' AND track_id = ?", [first.kept]).to_pylist()
    assert len(rows) == 1 and rows[0]["actor"].startswith("pipeline:stitch@")
    assert json.loads(rows[0]["after"])["evidence"] == first.evidence
    before = detection_identities(gapped, "v")
    undo(gapped, "v", first.kept)
    assert _tracks(gapped) == 4
    parted = detection_identities(gapped, "v")
    moved = {k for k, t in parted.items() if t == first.merged}
    assert moved and all(before[k] == first.kept for k in moved)  # back under its own id
    # Stitching again leaves the parted pair apart and makes no other link.
    again = stitch_video(gapped, "v")
    assert again.links == () and _tracks(gapped) == 4


def test_the_settings_are_recorded_and_unfitted_tracks_refused(flight, stores, tmp_path):
    _, gapped = stores
    stitch_video(gapped, "v", StitchConfig(max_gap=3))
    with open_for_reading(gapped) as opened:
        run = opened.query("SELECT payload FROM events WHERE event_type = 'StitchingRan'"
                           ).to_pylist()[-1]
    payload = json.loads(run["payload"])
    assert payload["settings"]["max_gap"] == 3 and payload["n_links"] == 0
    bare = _store(flight, tmp_path / "bare", "gsam2-gap", fit=False)
    with pytest.raises(InputError, match="wildlift fit"):
        stitch_video(bare, "v")


def test_the_command_prints_each_link_and_refuses_bad_input_in_one_line(stores):
    from click.testing import CliRunner

    from wildlift.cli import main

    _, gapped = stores
    runner = CliRunner()
    dry = runner.invoke(main, ["stitch", "--store", str(gapped), "v", "--dry-run"])
    assert dry.exit_code == 0, dry.output
    lines = dry.stdout.strip().splitlines()
    assert len(lines) == 4 and all("continues track" in line for line in lines[:3])
    assert lines[-1] == "v: would link 3 pairs among 6 tracks" and _tracks(gapped) == 6
    done = runner.invoke(main, ["stitch", "--store", str(gapped), "v"])
    assert done.exit_code == 0 and "linked 3 pairs among 6 tracks" in done.stdout
    assert _tracks(gapped) == 3
    wrong = runner.invoke(main, ["stitch", "--store", str(gapped), "nope"])
    assert wrong.exit_code == 1 and len(wrong.stderr.strip().splitlines()) == 1
    assert "not in the store" in wrong.stderr
    assert runner.invoke(main, ["stitch", "--store", str(gapped), "v", "--max-gap",
                                "0"]).exit_code == 2


def test_a_link_that_would_change_a_persons_boxes_is_not_made(stores):
    from wildlift.annotate.service import keyframe

    _, gapped = stores
    link = stitch_video(gapped, "v", dry_run=True).links[0]
    with open_for_reading(gapped) as opened:
        spans = {r["track_id"]: (r["a"], r["b"]) for r in opened.query(
            "SELECT track_id, min(frame) AS a, max(frame) AS b FROM boxes GROUP BY 1"
            ).to_pylist()}
    # Full keyframes inside each piece: joined, the frames between would interpolate.
    keyframe(gapped, "v", link.kept, spans[link.kept][0] + 2, "full")
    keyframe(gapped, "v", link.merged, spans[link.merged][1] - 2, "full")
    result = stitch_video(gapped, "v")
    assert len(result.links) == 2 and link.merged not in {x.merged for x in result.links}
    assert len(result.warnings) == 1 and "would change boxes at frames" in result.warnings[0]
    assert _tracks(gapped) == 4
