"""The whole RT stage on a simulated flight: ingest, reconstruct, segment, lift and track,
each through its service call, read back through the views."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from wildlift import service as store_service
from wildlift.errors import InputError
from wildlift.io import cut3r
from wildlift.rt import service
from wildlift.rt.backends import reconstruction_backend, segmentation_backend
from wildlift.sim import PRESETS, SimOptions, simulate

FRAMES = 24


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight") / "zebra"
    # The harsh preset these tracking bounds were measured under.
    simulate(out, "zebra-crossing", 0, frames=FRAMES, size=(240, 136),
             options=SimOptions(reconstruction=PRESETS["harsh"]))
    return out


def _query(store, sql, params=()):
    with store_service.open_for_reading(store) as opened:
        return opened.query(sql, list(params)).to_pylist()


@pytest.fixture(scope="module")
def tracked(tmp_path_factory, flight):
    store = tmp_path_factory.mktemp("store") / "s"
    store_service.init_store(store)
    service.ingest(store, flight / "video.mp4", telemetry=flight / "video.SRT", prompt=["zebra"],
                   video_id="z1")
    service.reconstruct(store, "z1", reconstruction_backend("synthetic", input_dir=flight))
    service.segment(store, "z1", segmentation_backend("synthetic", input_dir=flight))
    service.track_video(store, "z1")
    return store


def test_ingest_registers_the_video_and_matches_telemetry_by_time(tracked, flight):
    video = _query(tracked, "SELECT * FROM videos")[0]
    assert (video["video_id"], video["n_frames"], video["width"], video["height"]) == (
        "z1", FRAMES, 240, 136)
    assert video["fps"] == pytest.approx(7.5) and video["species_prompt"] == "zebra"
    assert video["sha256"] == hashlib.sha256((flight / "video.mp4").read_bytes()).hexdigest()
    assert video["telemetry_family"]
    frames = _query(tracked, "SELECT * FROM frames ORDER BY frame")
    cameras = pq.read_table(flight / "ground_truth" / "cameras.parquet").to_pylist()
    assert len(frames) == FRAMES
    for f, cam in zip(frames, cameras, strict=True):
        assert f["t"] == pytest.approx(cam["t"])
        assert f["gimbal_pitch"] == pytest.approx(cam["gimbal_pitch"], abs=0.05)
        assert f["lat"] == pytest.approx(cam["lat"], abs=1e-6)
        assert f["rel_alt"] == pytest.approx(cam["rel_alt"], abs=1e-3)
        # The cue's own clock (a naive local time) runs with the video's.
        since = (f["local_time"] - frames[0]["local_time"]).total_seconds()
        assert since == pytest.approx(f["t"] - frames[0]["t"], abs=2e-3)


def test_sampling_at_a_lower_rate_keeps_times_and_source_frames(tmp_path, flight):
    store = tmp_path / "s"
    store_service.init_store(store)
    service.ingest(store, flight / "video.mp4", fps=2.5, video_id="slow")
    frames = _query(store, "SELECT frame, source_frame, t FROM frames ORDER BY frame")
    assert [f["source_frame"] for f in frames] == list(range(0, FRAMES, 3))
    assert [f["frame"] for f in frames] == list(range(len(frames)))
    assert all(f["t"] == pytest.approx(f["source_frame"] / 7.5) for f in frames)


def test_the_reconstruction_is_anchored_at_the_first_camera(tracked):
    frames = _query(tracked, "SELECT frame, cam2world, K, model_width, model_height, "
                    "depth_artifact FROM frames ORDER BY frame")
    assert np.allclose(np.array(frames[0]["cam2world"]).reshape(4, 4), np.eye(4), atol=1e-6)
    assert (frames[0]["model_width"], frames[0]["model_height"]) == (512, 288)
    assert all(f["depth_artifact"] for f in frames)


def test_precomputed_backends_read_the_simulators_model_folders(tmp_path, flight):
    store = tmp_path / "s"
    store_service.init_store(store)
    service.ingest(store, flight / "video.mp4", prompt=["zebra"], video_id="z2")
    service.reconstruct(store, "z2", reconstruction_backend("precomputed",
                                                            input_dir=flight / "cut3r"))
    service.segment(store, "z2", segmentation_backend("precomputed", input_dir=flight / "gsam2"))
    frames = _query(store, "SELECT frame, cam2world FROM frames ORDER BY frame")
    for f in frames:
        view = cut3r.read_frame(flight / "cut3r", f["frame"])
        assert np.allclose(np.array(f["cam2world"]).reshape(4, 4), view.cam2world, atol=1e-6)
    written = sum(len(json.loads(p.read_text())["annotations"])
                  for p in (flight / "gsam2").glob("*_results.json"))
    assert _query(store, "SELECT count(*) AS n FROM detections")[0]["n"] == written


def test_tracks_cover_the_detections_and_the_animals(tracked):
    rows = _query(tracked, "SELECT * FROM detections")
    assert rows and all(r["track_run_id"] for r in rows)
    kept = [r for r in rows if r["dropped"] is None]
    assert all(r["track_id"] is not None and r["n_points"] >= 5 for r in kept)
    tracklets = _query(tracked, "SELECT * FROM tracklets")
    assert 3 <= len(tracklets) <= 6  # three zebras; the merge of two may split one
    assert sum(t["n_frames"] for t in tracklets) == len(kept)
    runs = _query(tracked, "SELECT stage, settings FROM rt_runs ORDER BY global_position")
    assert [r["stage"] for r in runs] == ["reconstruct", "segment", "track"]
    assert json.loads(runs[-1]["settings"])["tracker"]["delta_max"] == 8.0


def test_detections_of_tracks_that_never_confirm_stay_with_the_reason(tmp_path, tracked):
    from wildlift.rt.track import TrackerConfig

    store = tmp_path / "copy"
    shutil.copytree(tracked, store)
    # More evidence than any of the flight's tracks gathers: none is an identity.
    result = service.track_video(store, "z1",
                                 tracker_config=TrackerConfig(birth_evidence=1000.0))
    rows = _query(store, "SELECT * FROM detections")
    unconfirmed = [r for r in rows if r["dropped"] and "never confirmed" in r["dropped"]]
    assert unconfirmed == [r for r in rows if r["n_points"] >= 5]
    assert all(r["track_id"] is None for r in rows)
    assert _query(store, "SELECT count(*) AS n FROM tracklets")[0]["n"] == 0
    # None is lost: every detection is still in the view, with its cluster.
    assert len(rows) == len(_query(tracked, "SELECT * FROM detections"))
    assert all(r["centroid_x"] is not None for r in unconfirmed)
    assert result.counts == {"tracks": 0, "assigned": 0, "dropped": len(rows)}
    runs = _query(store, "SELECT settings FROM rt_runs WHERE stage = 'track' "
                         "ORDER BY global_position")
    assert json.loads(runs[-1]["settings"])["tracker"]["birth_evidence"] == 1000.0


def test_a_new_segmentation_replaces_detections_and_clears_tracks(tmp_path, tracked, flight):
    store = tmp_path / "copy"
    shutil.copytree(tracked, store)
    before = _query(store, "SELECT count(*) AS n FROM detections")[0]["n"]
    service.segment(store, "z1", segmentation_backend("synthetic", input_dir=flight, seed=9))
    rows = _query(store, "SELECT track_id, seg_run_id FROM detections")
    assert len({r["seg_run_id"] for r in rows}) == 1
    assert all(r["track_id"] is None for r in rows)
    assert _query(store, "SELECT count(*) AS n FROM tracklets")[0]["n"] == 0
    service.track_video(store, "z1")
    assert _query(store, "SELECT count(*) AS n FROM tracklets")[0]["n"] > 0
    assert before > 0


def test_rebuilt_views_equal_the_incremental_ones(tmp_path, tracked):
    store_dir = tmp_path / "copy"
    shutil.copytree(tracked, store_dir)
    tables = ("videos", "frames", "detections", "tracklets", "rt_runs")
    order = {"frames": "frame", "detections": "frame, det_id", "tracklets": "track_id",
             "videos": "video_id", "rt_runs": "global_position"}
    before = {t: _query(store_dir, f"SELECT * FROM {t} ORDER BY {order[t]}") for t in tables}
    store = store_service.open_store(store_dir)
    with store:
        store.rebuild("rt")
    after = {t: _query(store_dir, f"SELECT * FROM {t} ORDER BY {order[t]}") for t in tables}
    assert before == after


def test_stages_out_of_order_are_one_line_errors(tmp_path, flight):
    store = tmp_path / "s"
    store_service.init_store(store)
    with pytest.raises(InputError, match="not in the store"):
        service.track_video(store, "nope")
    service.ingest(store, flight / "video.mp4", video_id="z3")
    with pytest.raises(InputError, match="no reconstruction"):
        service.track_video(store, "z3")
    with pytest.raises(InputError, match="no species prompt"):
        service.segment(store, "z3", segmentation_backend("synthetic", input_dir=flight))
    with pytest.raises(InputError, match="not a CUT3R output folder"):
        reconstruction_backend("precomputed", input_dir=tmp_path)
    with pytest.raises(InputError, match="needs --input"):
        segmentation_backend("precomputed")
    with pytest.raises(InputError, match="no such video"):
        service.ingest(store, tmp_path / "missing.mp4")
    (tmp_path / "junk.mp4").write_bytes(b"not a video")
    with pytest.raises(InputError, match="video"):
        service.ingest(store, tmp_path / "junk.mp4")
    assert _query(store, "SELECT count(*) AS n FROM videos")[0]["n"] == 1
