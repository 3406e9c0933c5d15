"""Domain events and their JSON Schemas stay in step."""

from __future__ import annotations

import dataclasses
import json

import pytest

from store import MemoryRecorder, NewEvent, SchemaError
from wildlift import events as ev
from wildlift.events import EVENT_CLASSES, NoteAdded, track_stream, video_stream
from wildlift.registry import schema_dir, schema_registry

RUN = "0190a8b2-6c5e-7d3a-9f00-1234567890ab"
EYE = [1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0]
EXAMPLES = {
    "NoteAdded": NoteAdded(video_id="v1", text="left flank scar", track_id=3, frame=40),
    "VideoRegistered": ev.VideoRegistered(
        video_id="v1", path="/data/DJI_0068.MP4", sha256="ab" * 32, fps=29.97, n_frames=300,
        width=1280, height=720, duration_s=10.01, sample_fps=10.0, species_prompt=["zebra"],
        frames=[{"frame": 0, "source_frame": 0, "t": 0.0}, {"frame": 1, "source_frame": 3,
                                                            "t": 0.1001}]),
    "VideoReplaced": ev.VideoReplaced(video_id="v1", previous_path="/data/a/DJI_0001.MP4",
                                      previous_sha256="ab" * 32, path="/data/b/DJI_0001.MP4",
                                      sha256="cd" * 32),
    "TelemetryMatched": ev.TelemetryMatched(
        video_id="v1", source="DJI_0068.SRT", sha256="cd" * 32, family="dji-srt-brackets",
        n_cues=300, n_skipped=0, frames=[{"frame": 0, "cue_index": 0, "lat": 0.3, "lon": 36.9,
                                          "timestamp": "2023-01-15T09:30:00.033",
                                          "gimbal_pitch": -30.0, "gimbal_roll": None}]),
    "FrameReconstructed": ev.FrameReconstructed(
        video_id="v1", run_id=RUN, frame=0, cam2world=EYE,
        K=[300.0, 0, 256, 0, 300.0, 144, 0, 0, 1], model_size=[512, 288], resized=[512, 288],
        crop=[0, 0], artifact={"artifact": "ab" * 32 + ".npz", "kind": "npz", "nbytes": 10}),
    "ReconstructionRan": ev.ReconstructionRan(video_id="v1", run_id=RUN, backend="precomputed",
                                              settings={"input": "/data/cut3r"}, n_frames=2),
    "DetectionsRecorded": ev.DetectionsRecorded(
        video_id="v1", run_id=RUN, frame=0,
        detections=[{"det_id": 0, "class_name": "zebra", "score": 0.9,
                     "bbox": [1.0, 2.0, 30.0, 20.0], "rle": {"size": [720, 1280],
                                                           "counts": "PPYo1"}}]),
    "SegmentationRan": ev.SegmentationRan(video_id="v1", run_id=RUN, backend="synthetic",
                                          prompt=["zebra"], settings={}, n_frames=2,
                                          n_detections=1),
    "FrameTracked": ev.FrameTracked(
        video_id="v1", run_id=RUN, seg_run_id=RUN, recon_run_id=RUN, frame=0,
        detections=[{"det_id": 0, "n_raw": 120, "n_points": 110, "centroid": [0.1, 0.2, 3.0],
                     "extent": [0.5, 0.2, 0.3], "dropped": None, "track_id": 1,
                     "reidentified": False}]),
    "BoxesFitted": ev.BoxesFitted(
        video_id="v1", run_id=RUN, track_run_id=RUN, track_id=1, up="gimbal",
        boxes=[{"frame": 0, "center": [0.0, 0.0, 1.0], "dims": [2.5, 0.7, 1.4],
                "quat": [1.0, 0, 0, 0], "heading_confidence": 0.8, "n_points": 120}]),
    "FittingRan": ev.FittingRan(video_id="v1", run_id=RUN, track_run_id=RUN,
                                settings={"trim": 0.02}, n_tracks=1, n_boxes=1,
                                scale={"metres_per_unit": 0.8, "spread": 0.03, "n_frames": 5,
                                       "per_frame": [{"frame": 0, "metres_per_unit": 0.79}]}),
    "BoxSet": ev.BoxSet(video_id="v1", track_id=1, frame=3, center=[0.1, 0.0, 1.0],
                        dims=[2.5, 0.7, 1.4], quat=[1.0, 0, 0, 0], source="edited"),
    "KeyframeSet": ev.KeyframeSet(video_id="v1", track_id=1, frame=3, mode="full"),
    "FacesLabelled": ev.FacesLabelled(video_id="v1", track_id=1, frame=3, front="-x",
                                      top="+z", left="-y"),
    "BoxReviewed": ev.BoxReviewed(video_id="v1", track_id=1, frame=3, verdict="accepted"),
    "TrackDimsSet": ev.TrackDimsSet(video_id="v1", track_id=1, frame=3, dims=[2.4, 0.6, 1.6]),
    "TracksMerged": ev.TracksMerged(video_id="v1", track_id=1, merged_track_id=4,
                                    prefer="merged", evidence={
                                        "gap_frames": 27, "distance_lengths": 3.1,
                                        "residual_lengths": 0.4, "allowed_lengths": 1.9,
                                        "shared_by": 6, "size_ratio": 1.1,
                                        "appearance_change": 0.7}),
    "StitchingRan": ev.StitchingRan(video_id="v1", run_id=RUN, track_run_id=RUN,
                                    fit_run_id=RUN, settings={"max_gap": 300}, n_tracks=9,
                                    n_links=2),
    "TrackSplit": ev.TrackSplit(video_id="v1", track_id=1, frame=30, new_track_id=9),
    "TracksImported": ev.TracksImported(
        video_id="v1", import_id=RUN, file="DJI_0068.xml", sha256="cd" * 32,
        format="cvat-video-1.1", convention="kabr", min_iou=0.5, seg_run_id=RUN,
        n_unsampled=3, n_outside=0, first_frame=0, last_frame=4,
        tracks=[{"cvat_track_id": 0, "label": "Grevy", "n_boxes": 5, "n_unmatched": 1,
                 "unmatched_frames": [4]}],
        matches=[{"frame": 0, "det_id": 2, "cvat_track_id": 0, "iou": 0.91}]),
    "TrackingRan": ev.TrackingRan(video_id="v1", run_id=RUN, seg_run_id=RUN, recon_run_id=RUN,
                                  lift={"iqr_factor": 1.5}, tracker={"delta_max": 8.0},
                                  n_tracks=1, n_assigned=1, n_dropped=0),
    "ViewpointsScored": ev.ViewpointsScored(
        video_id="v1", run_id=RUN, track_id=1, frames=[0, 1],
        faces={f: {"visible": [True, False], "cos_view": [0.8, -0.2], "v": [0.8, 0.0],
                   "a": [0.4, 0.0], "d": [0.9, 0.0], "r": [0.7, 0.0], "q": [0.7, 0.0],
                   "occlusion_pct": [12.5, None], "e": [0.7, 0.0], "grade": ["B", "F"],
                   "occluder": [2, None]}
               for f in ("front", "back", "left", "right", "top")},
        views={"azimuth_deg": [10.0, 170.0], "elevation_deg": [40.0, 35.0],
               "wildbook": ["upfront", "upback"], "dominant_face": ["front", None],
               "occlusion_pct": [12.5, None], "mask_overlap_pct": [10.0, None]},
        summary={"coverage": [0.5] * 5, "max_q": [0.7] * 5, "mean_e": [0.7, None, 0.7, 0.7, 0.7],
                 "best_frame": [0, None, 0, 0, 0], "worst_frame": [0, None, 0, 0, 0],
                 "diversity": 1.0, "n_covered": 4, "grade": "B",
                 "covered": ["front", "left", "right", "top"], "never_seen": ["back"],
                 "consistently_occluded": [], "mean_e_visible": 0.7,
                 "hard_to_photograph": False, "primary_occluder": 2},
        exemplars={"front": [{"frame": 0, "q": 0.7, "e": 0.7}], "back": [], "left": [],
                   "right": [], "top": []},
        suggestions=[{"face": "back", "reason": "never_seen", "frame": 1,
                      "azimuth_deg": 180.0, "elevation_deg": 30.0,
                      "direction_world": [-0.87, 0.0, 0.5], "bearing_deg": 215.0,
                      "elevation_world_deg": 30.0}]),
    "ViewpointsRan": ev.ViewpointsRan(video_id="v1", run_id=RUN, settings={"grid": 8},
                                      as_of_position=12, n_tracks=1, n_frames=2),
}


def test_every_event_class_has_its_schema_and_every_schema_a_class():
    on_disk = {(p.parent.name, int(p.stem[1:])) for p in schema_dir().glob("*/v*.json")}
    latest = {(name, cls.SCHEMA_VERSION) for name, cls in EVENT_CLASSES.items()}
    assert latest <= on_disk
    assert {name for name, _ in on_disk} == set(EVENT_CLASSES)
    assert set(EXAMPLES) == set(EVENT_CLASSES)  # a new event type needs an example here


@pytest.mark.parametrize("name", sorted(EVENT_CLASSES))
def test_events_are_frozen_and_round_trip_through_the_store(name):
    event = EXAMPLES[name]
    with pytest.raises(dataclasses.FrozenInstanceError):
        event.video_id = "other"  # type: ignore[misc]
    recorder = MemoryRecorder(schema_registry())
    recorder.append(video_stream("v1"), [event.to_new_event(actor="user:ana")])
    stored = recorder.read()[0]
    assert stored.actor == "user:ana"
    assert type(event).from_recorded(stored) == event


def test_a_v1_merge_reads_as_v2_keeping_the_first_tracks_boxes():
    recorder = MemoryRecorder(schema_registry())
    recorder.append(track_stream("v1", 1), [NewEvent(
        event_type="TracksMerged", schema_version=1, actor="user:ana",
        payload={"video_id": "v1", "track_id": 1, "merged_track_id": 4})])
    stored = recorder.read()[0]
    assert ev.TracksMerged.from_recorded(stored) == ev.TracksMerged(
        video_id="v1", track_id=1, merged_track_id=4, prefer="kept")


def test_a_v3_stitched_merge_reads_as_v4_with_its_appearance_unseen():
    evidence = {"gap_frames": 27, "distance_lengths": 3.1, "residual_lengths": 0.4,
                "allowed_lengths": 1.9, "shared_by": 6, "size_ratio": 1.1}
    recorder = MemoryRecorder(schema_registry())
    recorder.append(track_stream("v1", 1), [NewEvent(
        event_type="TracksMerged", schema_version=3, actor="pipeline:stitch@0.1.0",
        payload={"video_id": "v1", "track_id": 1, "merged_track_id": 4, "prefer": "kept",
                 "evidence": evidence}), NewEvent(
        event_type="TracksMerged", schema_version=3, actor="user:ana",
        payload={"video_id": "v1", "track_id": 1, "merged_track_id": 5, "prefer": "kept"})])
    automatic, person = (ev.TracksMerged.from_recorded(e) for e in recorder.read())
    assert automatic.evidence == {**evidence, "appearance_change": None}
    assert person.evidence is None


def test_a_v2_fit_reads_as_v3_without_a_silhouette_and_a_size_may_be_cleared():
    box = {"frame": 0, "center": [0.0, 0.0, 1.0], "dims": [2.0, 1.0, 1.0],
           "quat": [1.0, 0.0, 0.0, 0.0], "heading_confidence": 0.5, "n_points": 40,
           "confidence": 0.4, "inliers": 0.8}
    recorder = MemoryRecorder(schema_registry())
    recorder.append(video_stream("v1"), [NewEvent(
        event_type="BoxesFitted", schema_version=2, payload={
            "video_id": "v1", "run_id": RUN, "track_run_id": RUN, "track_id": 1,
            "up": "gimbal", "boxes": [box]})])
    fitted = ev.BoxesFitted.from_recorded(recorder.read()[0])
    assert fitted.boxes == [{**box, "silhouette": None}]
    cleared = ev.TrackDimsSet(video_id="v1", track_id=1, frame=0)
    recorder.append(video_stream("v1"), [cleared.to_new_event()])
    assert ev.TrackDimsSet.from_recorded(recorder.read()[1]) == cleared
    with pytest.raises(SchemaError, match="dims"):
        recorder.append(video_stream("v1"), [ev.TrackDimsSet(
            video_id="v1", track_id=1, frame=0, dims=[1.0, 0.0, 1.0]).to_new_event()])


def test_a_v1_fit_reads_as_v2_with_no_confidence():
    box = {"frame": 0, "center": [0.0, 0.0, 1.0], "dims": [2.0, 1.0, 1.0],
           "quat": [1.0, 0.0, 0.0, 0.0], "heading_confidence": 0.5, "n_points": 40}
    recorder = MemoryRecorder(schema_registry())
    recorder.append(video_stream("v1"), [NewEvent(
        event_type="BoxesFitted", schema_version=1, payload={
            "video_id": "v1", "run_id": RUN, "track_run_id": RUN, "track_id": 1,
            "up": "gimbal", "boxes": [box]})])
    fitted = ev.BoxesFitted.from_recorded(recorder.read()[0])
    assert fitted.boxes == [{**box, "confidence": None, "inliers": None, "silhouette": None}]
    # v2 takes the fit's figures, and nothing outside [0, 1].
    with pytest.raises(SchemaError, match="confidence"):
        recorder.append(video_stream("v1"), [ev.BoxesFitted(
            video_id="v1", run_id=RUN, track_run_id=RUN, track_id=1, up="gimbal",
            boxes=[{**box, "confidence": 1.5}]).to_new_event()])


def test_schema_files_are_strict_documents():
    for path in schema_dir().glob("*/v*.json"):
        schema = json.loads(path.read_text())
        assert schema["$schema"].endswith("2020-12/schema"), path
        assert schema["additionalProperties"] is False, path
        assert schema["title"].startswith(path.parent.name), path


def test_stream_names():
    assert video_stream("v1") == "video:v1"
    assert track_stream("v1", 7) == "track:v1:7"
    with pytest.raises(Exception, match="stream id"):
        MemoryRecorder(schema_registry()).append("video:bad id", [])
