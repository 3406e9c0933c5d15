"""The exporters' shared ground: no name from the data writes outside the folder, and a
box keeps its species and its detection through merges and splits."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from support.reliability import record

from exporters.source import in_metres, inside, load_export
from wildlift.annotate import service as annotate
from wildlift.errors import ExportError, InputError
from wildlift.geometry import transform_points
from wildlift.service import open_for_reading


def test_names_from_the_data_never_leave_the_export_folder(tmp_path):
    assert inside(tmp_path, "images/v1/000001.jpg") == (tmp_path / "images/v1/000001.jpg"
                                                        ).resolve()
    for escape in ("../x.txt", "images/../../x", "/etc/passwd", "seqinfo/../../../x.ini", "."):
        with pytest.raises(ExportError, match="outside the export folder"):
            inside(tmp_path, escape)
    assert list(tmp_path.iterdir()) == []
    record("security", "export paths that would leave the export folder", refused=5)


def test_split_and_merged_tracks_keep_their_species_and_masks(survey, tmp_path):
    store = tmp_path / "store"
    shutil.copytree(survey.store, store)
    before = load_export(store).videos[0]
    track = int(np.bincount(before.track_ids).argmax())  # the longest track
    frames = before.frames[before.track_ids == track]
    species = before.classes[int(np.nonzero(before.track_ids == track)[0][0])]
    new = annotate.split(store, "herd", track, int(frames[len(frames) // 2])).new_track_id
    after = load_export(store).videos[0]
    mine = after.track_ids == new
    assert mine.any() and {after.classes[i] for i in np.nonzero(mine)[0]} == {species}
    # Every exported box keeps the mask and 2D box of the detection it was fitted to.
    key = {(f, t): i for i, (f, t) in enumerate(zip(before.frames, before.track_ids,
                                                    strict=True))}
    for i in np.nonzero(mine)[0]:
        j = key[after.frames[i], track]
        assert after.rles[i] == before.rles[j]
        assert np.array_equal(after.bbox2d[i], before.bbox2d[j], equal_nan=True)
    annotate.merge(store, "herd", track, new)
    again = load_export(store).videos[0]
    assert np.array_equal(again.track_ids, before.track_ids) and again.rles == before.rles
    assert again.classes == before.classes


def _tracks_at(store, frame: int) -> set[int]:
    with open_for_reading(store) as opened:
        return {r["track_id"] for r in opened.query(
            "SELECT track_id FROM boxes WHERE frame = ?", [frame]).to_pylist()}


def test_boxes_the_selection_leaves_out_of_an_exported_frame_are_unlabelled(survey):
    (everything,) = load_export(survey.store).videos
    (video,) = load_export(survey.store, only_reviewed=True).videos
    unlabelled = video.unlabelled
    assert sorted(set(unlabelled.frames)) == sorted(set(video.frames)) == [0, 2]
    for frame in (0, 2):
        exported = set(video.track_ids[video.rows_at(frame)])
        rows = unlabelled.rows_at(frame)
        others = [i for i in everything.rows_at(frame) if everything.track_ids[i] not in exported]
        assert len(rows) == len(others) == 6
        for j, i in zip(rows, others, strict=True):  # both in track order
            box = unlabelled.box(int(j))
            np.testing.assert_allclose(box.center, everything.boxes[int(i)].center)
            np.testing.assert_allclose(box.rotation, everything.boxes[int(i)].rotation)
            np.testing.assert_array_equal(unlabelled.bbox2d[j], everything.bbox2d[i])
            assert unlabelled.classes[j] == everything.classes[i]
    # Without a selection, nothing is left out: every detection of the survey has a box.
    assert len(everything.unlabelled) == 0


def test_a_rejected_box_is_no_animal(survey):
    track, frame = survey.rejected
    (video,) = load_export(survey.store, where=f"b.frame = {frame}").videos
    assert set(video.track_ids) == _tracks_at(survey.store, frame) - {track}
    assert len(video.unlabelled) == 0  # neither its box nor its detection


def test_detections_without_a_box_are_unlabelled(strays):
    (video,) = load_export(strays.store).videos
    unlabelled = video.unlabelled
    assert list(unlabelled.frames) == [strays.untracked[0], strays.dropped[0]]
    assert list(unlabelled.box_rows) == [-1, -1] and unlabelled.box(0) is None
    assert unlabelled.classes == ["zebra", "zebra"]
    np.testing.assert_array_equal(unlabelled.bbox2d, [strays.untracked[1], strays.dropped[1]])
    assert np.isnan(unlabelled.occlusion_pct).all()
    # Only in exported frames: a selection without frame 3 keeps frame 4's.
    (video,) = load_export(strays.store, where="b.frame <> 3").videos
    assert list(video.unlabelled.frames) == [strays.dropped[0]]


def test_in_metres_scales_lengths_and_keeps_every_pixel(survey):
    data = load_export(survey.store)
    (video,) = data.videos
    f = video.metres_per_unit
    scaled, unit = in_metres(data, "auto")
    (metric,) = scaled.videos
    assert unit == "metres" and metric.scale == f
    assert np.allclose(metric.boxes.center, video.boxes.center * f)
    assert np.allclose(metric.boxes.dims, video.boxes.dims * f)
    assert np.allclose(metric.boxes.quat_wxyz, video.boxes.quat_wxyz)
    # A uniform scale of the world moves no pixel: every box corner projects where it did.
    def pixels(v, i: int):
        cam = v.cameras[int(v.frames[i])]
        local = transform_points(np.linalg.inv(cam.cam2world), v.boxes[i].corners()[0])
        uv = local @ cam.K.T
        return uv[:, :2] / uv[:, 2:]

    for i in range(min(20, len(video.frames))):
        assert np.allclose(pixels(metric, i), pixels(video, i), atol=1e-6)
    assert in_metres(data, "reconstruction") == (data, "reconstruction units")
    # A video without a scale: all in reconstruction units, or refused when metres are asked.
    import dataclasses

    unscaled = dataclasses.replace(data, videos=[dataclasses.replace(video,
                                                                     metres_per_unit=None)])
    assert in_metres(unscaled, "auto")[1] == "reconstruction units"
    with pytest.raises(InputError, match="no scale from the telemetry for herd"):
        in_metres(unscaled, "metres")
    with pytest.raises(InputError, match="--units"):
        in_metres(data, "feet")


def test_a_box_a_person_set_in_a_gap_has_no_detection_and_still_exports(survey, tmp_path):
    from wildlift import reads

    store = tmp_path / "store"
    shutil.copytree(survey.store, store)
    with open_for_reading(store) as opened:
        frames = {r["frame"] for r in opened.query(
            "SELECT frame FROM boxes WHERE track_id = 1").to_pylist()}
    frame = min(set(range(16)) - frames)  # a frame of the video where track 1 has no box
    annotate.set_box(store, "herd", 1, frame, center=[0.0, 0.0, 50.0])
    table = reads.box_table(store, "herd")
    (i,) = np.nonzero((table.track_ids == 1) & (table.frames == frame))[0]
    assert table.det_track_ids[i] == -1 and table.rles[i] is None
    assert np.isnan(table.bbox2d[i]).all()
    assert load_export(store).n_boxes == load_export(survey.store).n_boxes + int(
        table.has_camera[i])
