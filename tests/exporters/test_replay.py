"""The Rerun replay: read the .rrd back with Rerun's own reader and compare with the store."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from exporters.replay import APPLICATION_ID, box_archetypes, recording_id, replay
from exporters.source import ExportSet
from wildlift.errors import InputError
from wildlift.geometry import OrientedBoxes, quat_to_matrix, xyzw_to_wxyz
from wildlift.service import open_for_reading
from wildlift.viewpoint.visibility import semantic_boxes

ROOT = "/world/herd"
S = np.sqrt(0.5)


class Recording:
    """Every non-static row of each entity (chunks concatenated, ordered by the index)."""

    def __init__(self, path: Path) -> None:
        reader = RrdReader(path)
        self.entries = reader.recordings()
        self.blueprints = reader.blueprints()
        self.timelines: dict[str, set[str]] = defaultdict(set)
        self.static: set[str] = set()
        batches: dict[str, list[pa.RecordBatch]] = defaultdict(list)
        for chunk in reader.stream().to_chunks():
            self.timelines[chunk.entity_path] |= set(chunk.timeline_names)
            if chunk.is_static:
                self.static.add(chunk.entity_path)
            else:
                batches[chunk.entity_path].append(chunk.to_record_batch())
        self.rows: dict[str, list[dict]] = {}
        for entity, parts in batches.items():
            rows = []
            for batch in parts:
                keep = [n for n in batch.schema.names
                        if n not in ("log_time", "time", "rerun.controls.RowId")]
                rows += batch.select(keep).to_pylist()
            index = "edit" if "edit" in rows[0] else "frame"
            self.rows[entity] = sorted(rows, key=lambda r: r[index])

    def entities(self) -> set[str]:
        return set(self.timelines)

    def at(self, entity: str, frame: int) -> dict:
        (row,) = [r for r in self.rows[entity] if r["frame"] == frame]
        return row

    def tree(self) -> dict[str, tuple[tuple[str, ...], int]]:
        """Entity -> (timelines, number of rows): what must not change between runs."""
        return {e: (tuple(sorted(self.timelines[e])), len(self.rows.get(e, ())))
                for e in self.timelines}


# --- without a store -------------------------------------------------------------------


def test_box_quaternions_are_xyzw_in_the_file(tmp_path):
    """A box turned 90 degrees about z is wxyz (0.7071, 0, 0, 0.7071) in our code and
    xyzw (0, 0, 0.7071, 0.7071) in the file; its heading arrow points along world +y."""
    box = OrientedBoxes(np.array([[1.0, 2.0, 3.0]]), np.array([[4.0, 2.0, 1.0]]),
                        np.array([[S, 0.0, 0.0, S]]))
    boxes, arrows = box_archetypes(box, [3], [1])
    path = tmp_path / "box.rrd"
    rec = rr.RecordingStream(APPLICATION_ID, recording_id="unit")
    rec.save(path)
    rec.set_time("frame", sequence=0)
    rec.log("/world/v/boxes", boxes)
    rec.log("/world/v/heading", arrows)
    rec.flush()
    rec.disconnect()
    recording = Recording(path)
    row = recording.at("/world/v/boxes", 0)
    np.testing.assert_allclose(row["Boxes3D:quaternions"], [[0.0, 0.0, S, S]], atol=1e-6)
    np.testing.assert_allclose(row["Boxes3D:centers"], [[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(row["Boxes3D:half_sizes"], [[2.0, 1.0, 0.5]])
    assert row["Boxes3D:labels"] == ["track 3"]
    arrow = recording.at("/world/v/heading", 0)
    np.testing.assert_allclose(arrow["Arrows3D:vectors"], [[0.0, 3.0, 0.0]], atol=1e-6)
    np.testing.assert_allclose(arrow["Arrows3D:origins"], [[1.0, 2.0, 3.0]])


def test_recording_id_follows_position_and_videos():
    a = recording_id(ExportSet([], 7), {})
    assert a == recording_id(ExportSet([], 7), {})
    assert a != recording_id(ExportSet([], 8), {})


def test_negative_max_points_or_trail_is_refused(tmp_path):
    with pytest.raises(InputError, match="max-points"):
        replay(tmp_path / "store", tmp_path / "out.rrd", max_points=-1)
    with pytest.raises(InputError, match="trail"):
        replay(tmp_path / "store", tmp_path / "out.rrd", trail=-1)


@pytest.mark.slow
def test_a_trail_draws_the_last_frames_of_each_path(survey, tmp_path):
    short = Recording(replay(survey.store, tmp_path / "short.rrd", max_points=0,
                             trail=3).files[0])
    rows = short.rows[f"{ROOT}/trajectories"]
    assert max(len(s) for r in rows for s in r["LineStrips3D:strips"]) == 3
    assert any(len(s) == 3 for s in rows[-1]["LineStrips3D:strips"])


# --- on the survey store ---------------------------------------------------------------


@pytest.fixture(scope="module")
def replayed(survey, tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "sub" / "herd.rrd"
    result = replay(survey.store, out)
    return out, result, Recording(out)


def _query(store: Path, sql: str, params=()) -> list[dict]:
    with open_for_reading(store) as opened:
        return opened.query(sql, list(params)).to_pylist()


@pytest.mark.slow
def test_result_and_recording_identity(replayed, survey):
    out, result, recording = replayed
    assert result.files == [out] and result.out_dir == out.parent
    assert result.n_videos == 1
    (n,) = [r["n"] for r in _query(survey.store, "SELECT count(*) AS n FROM boxes WHERE "
                                   "reviewed IS DISTINCT FROM 'rejected'")]
    assert result.n_boxes == n
    (entry,) = recording.entries
    assert entry.application_id == "wildlift"
    assert len(recording.blueprints) == 1
    assert not list(out.parent.glob("*.partial"))


@pytest.mark.slow
def test_entity_layout_and_frames(replayed, survey):
    _, _, recording = replayed
    per_frame = [f"{ROOT}/{e}" for e in ("camera", "camera/image", "camera/image/segmentation",
                                         "points", "boxes", "heading", "trajectories")]
    assert set(per_frame) | {"/world", ROOT, f"{ROOT}/history"} <= recording.entities()
    assert {"/world", ROOT} <= recording.static
    frames = [r["frame"] for r in _query(survey.store, "SELECT frame FROM frames WHERE "
                                         "video_id = 'herd' AND cam2world IS NOT NULL "
                                         "ORDER BY frame")]
    assert len(frames) == 16
    for entity in per_frame:
        assert {"frame", "time"} <= recording.timelines[entity]
        assert [r["frame"] for r in recording.rows[entity]] == frames, entity
    image = recording.at(f"{ROOT}/camera/image", 0)
    assert image["EncodedImage:media_type"] == ["image/jpeg"]
    assert image["Pinhole:resolution"] == [[320.0, 180.0]]
    segmentation = recording.at(f"{ROOT}/camera/image/segmentation", 0)
    assert segmentation["SegmentationImage:format"][0]["width"] == 320
    for row in recording.rows[f"{ROOT}/points"]:
        assert 0 < len(row["Points3D:positions"]) <= 20_000
        assert len(row["Points3D:colors"]) == len(row["Points3D:positions"])


@pytest.mark.slow
def test_camera_is_cam2world_with_xyzw_quaternion_and_pinhole_k(replayed, survey):
    _, _, recording = replayed
    (cam,) = _query(survey.store, "SELECT cam2world FROM frames WHERE video_id = 'herd' AND "
                                  "frame = 5")
    c2w = np.asarray(cam["cam2world"]).reshape(4, 4)
    row = recording.at(f"{ROOT}/camera", 5)
    np.testing.assert_allclose(row["Transform3D:translation"][0], c2w[:3, 3], atol=1e-5)
    q = np.asarray(row["Transform3D:quaternion"][0], dtype=float)
    np.testing.assert_allclose(quat_to_matrix(xyzw_to_wxyz(q)), c2w[:3, :3], atol=1e-5)
    k_stored = np.asarray(recording.at(f"{ROOT}/camera/image", 5)["Pinhole:image_from_camera"][0])
    k = k_stored.reshape(3, 3).T  # Rerun's Mat3x3 is column-major
    assert k[0, 2] == pytest.approx(159.8125, abs=0.01) and k[2, 2] == 1.0
    assert k[0, 0] > 0 and k[0, 1] == 0.0
    image = recording.at(f"{ROOT}/camera/image", 5)
    assert image["Pinhole:camera_xyz"] == [[3, 2, 5]]  # Right, Down, Forward (OpenCV)


@pytest.mark.slow
def test_boxes_match_the_store(replayed, survey):
    _, _, recording = replayed
    track, frame = survey.rejected
    store_rows = _query(survey.store, """
        SELECT b.track_id, b.cx, b.cy, b.cz, b.l, b.w, b.h, b.qw, b.qx, b.qy, b.qz, b.reviewed,
               f.front, f."left", f.top
        FROM boxes b JOIN face_labels f USING (video_id, track_id, frame)
        WHERE b.video_id = 'herd' AND b.frame = ? ORDER BY b.track_id""", [frame])
    kept = [r for r in store_rows if r["reviewed"] != "rejected"]
    assert len(kept) == len(store_rows) - 1
    row = recording.at(f"{ROOT}/boxes", frame)
    assert len(row["Boxes3D:centers"]) == len(kept)
    assert row["Boxes3D:labels"] == [f"track {r['track_id']}" for r in kept]
    assert f"track {track}" not in row["Boxes3D:labels"]
    # One box, against the boxes view: the same centre, and the same box in space (the
    # semantic axes may permute the fitted ones); the xyzw quaternion and half sizes are
    # the semantic box's exactly.
    r = kept[0]
    fitted = OrientedBoxes(np.array([[r["cx"], r["cy"], r["cz"]]]),
                           np.array([[r["l"], r["w"], r["h"]]]),
                           np.array([[r["qw"], r["qx"], r["qy"], r["qz"]]]))
    semantic = semantic_boxes(fitted, [{"front": r["front"], "left": r["left"],
                                        "top": r["top"]}])
    center = np.asarray(row["Boxes3D:centers"][0], dtype=float)
    half = np.asarray(row["Boxes3D:half_sizes"][0], dtype=float)
    q_xyzw = np.asarray(row["Boxes3D:quaternions"][0], dtype=float)
    np.testing.assert_allclose(center, fitted.center[0], rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(half, semantic.dims[0] / 2, rtol=1e-6)
    np.testing.assert_allclose(q_xyzw, semantic.quat_wxyz[0, [1, 2, 3, 0]], atol=1e-6)
    from_file = OrientedBoxes(center[None], 2 * half[None], xyzw_to_wxyz(q_xyzw)[None])
    np.testing.assert_allclose(np.sort(from_file.corners()[0], axis=0),
                               np.sort(fitted.corners()[0], axis=0), atol=1e-4)
    # Frames without boxes clear them (and the headings) instead of keeping the last ones.
    empty = [f["frame"] for f in _query(
        survey.store, "SELECT frame FROM frames WHERE video_id = 'herd' AND frame NOT IN "
        "(SELECT frame FROM boxes WHERE video_id = 'herd')")]
    assert empty
    assert recording.at(f"{ROOT}/boxes", empty[0])["Boxes3D:centers"] == []
    assert recording.at(f"{ROOT}/heading", empty[0])["Arrows3D:vectors"] == []


@pytest.mark.slow
def test_trajectories_grow_with_the_frames(replayed, survey):
    _, _, recording = replayed
    rows = recording.rows[f"{ROOT}/trajectories"]
    assert rows[0]["LineStrips3D:strips"] == []  # one centre is not a line yet
    lengths = [sum(len(s) for s in r["LineStrips3D:strips"]) for r in rows]
    assert lengths == sorted(lengths) and lengths[-1] > 0
    last = rows[-1]
    track = int(last["LineStrips3D:labels"][0].split()[1])
    centres = _query(survey.store, "SELECT cx, cy, cz FROM boxes WHERE video_id = 'herd' AND "
                     "track_id = ? AND reviewed IS DISTINCT FROM 'rejected' ORDER BY frame",
                     [track])
    np.testing.assert_allclose(last["LineStrips3D:strips"][0],
                               [[c["cx"], c["cy"], c["cz"]] for c in centres], atol=1e-4)


@pytest.mark.slow
def test_history_rows_on_the_edit_timeline(replayed, survey):
    _, _, recording = replayed
    history = _query(survey.store, "SELECT global_position, actor, event_type FROM history "
                                   "WHERE video_id = 'herd' ORDER BY global_position")
    assert history
    rows = recording.rows[f"{ROOT}/history"]
    assert len(rows) == len(history)
    assert recording.timelines[f"{ROOT}/history"] >= {"edit"}
    assert "frame" not in recording.timelines[f"{ROOT}/history"]
    assert [r["edit"] for r in rows] == [h["global_position"] for h in history]
    assert [r["event_type"] for r in rows] == [[h["event_type"]] for h in history]
    assert [r["actor"] for r in rows] == [[h["actor"]] for h in history]
    assert all(r["TextLog:text"][0].startswith(h["event_type"])
               for r, h in zip(rows, history, strict=True))


@pytest.mark.slow
def test_face_quality_scalars(replayed, survey):
    _, _, recording = replayed
    series = _query(survey.store, "SELECT track_id, face, count(*) AS n FROM face_visibility "
                    "WHERE video_id = 'herd' AND q IS NOT NULL GROUP BY ALL")
    assert series
    found = {e for e in recording.entities() if e.startswith(f"{ROOT}/quality/")}
    assert found == {f"{ROOT}/quality/track_{s['track_id']}/{s['face']}" for s in series}
    s = series[0]
    rows = recording.rows[f"{ROOT}/quality/track_{s['track_id']}/{s['face']}"]
    assert len(rows) == s["n"]
    values = _query(survey.store, "SELECT frame, q FROM face_visibility WHERE video_id = 'herd' "
                    "AND track_id = ? AND face = ? AND q IS NOT NULL ORDER BY frame",
                    [s["track_id"], s["face"]])
    assert [r["frame"] for r in rows] == [v["frame"] for v in values]
    np.testing.assert_allclose([r["Scalars:scalars"][0] for r in rows], [v["q"] for v in values])


@pytest.mark.slow
def test_rerun_verifies_the_file(replayed):
    out, _, _ = replayed
    cli = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if cli is None:
        pytest.skip("no rerun CLI")
    env = {**os.environ, "CI": "true"}  # no analytics banner
    helped = subprocess.run([cli, "rrd", "--help"], capture_output=True, text=True, env=env,
                            timeout=60, check=False)
    if "verify" not in helped.stdout:
        pytest.skip("this rerun has no `rrd verify`")
    done = subprocess.run([cli, "rrd", "verify", str(out)], capture_output=True, text=True,
                          env=env, timeout=120, check=False)
    assert done.returncode == 0, done.stdout + done.stderr


@pytest.mark.slow
def test_same_store_same_entities_and_recording_id(replayed, survey, tmp_path):
    _, _, first = replayed
    again = Recording(replay(survey.store, tmp_path / "again.rrd", videos=["herd"]).files[0])
    assert again.entries[0].recording_id == first.entries[0].recording_id
    assert again.tree() == first.tree()


@pytest.mark.slow
def test_max_points_cuts_and_zero_drops_the_clouds(survey, tmp_path):
    few = Recording(replay(survey.store, tmp_path / "few.rrd", max_points=50).files[0])
    assert {len(r["Points3D:positions"]) for r in few.rows[f"{ROOT}/points"]} == {50}
    none = Recording(replay(survey.store, tmp_path / "none.rrd", max_points=0).files[0])
    assert f"{ROOT}/points" not in none.entities()
    assert f"{ROOT}/boxes" in none.entities()


@pytest.mark.slow
def test_unknown_video_is_refused(survey, tmp_path):
    with pytest.raises(InputError, match="nope"):
        replay(survey.store, tmp_path / "x.rrd", videos=["nope"])
    assert not (tmp_path / "x.rrd").exists()
