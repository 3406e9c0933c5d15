"""The Omni3D exporter: conventions locked on hand-built boxes, then the `survey` store read
back through pycocotools, checked corner by corner against our own projection, against a
golden file, and for byte-identical reruns."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from exporters.omni3d import CORNER_SIGNS, P, box_in_camera, dumps, export_omni3d
from exporters.source import ExportSet, FrameCamera, Unlabelled, VideoExport, load_export
from wildlift.errors import InputError
from wildlift.geometry import OrientedBoxes, intrinsics, project, transform_points
from wildlift.io.cut3r import Cut3rLayout

GOLDEN = Path(__file__).parent / "golden" / "omni3d" / "Omni3D_WildLIFT_train.first2.json"
IS_IGNORE_KEYS = ("behind_camera", "valid3D", "dimensions", "center_cam", "lidar_pts",
                  "segmentation_pts", "depth_error", "truncation", "visibility")
"""What cubercnn's ``is_ignore`` indexes directly (``cubercnn/data/datasets.py``)."""
WL_CORNER_OF_OMNI = [4, 5, 1, 0, 6, 7, 3, 2]
"""Omni3D corner v_i is ``OrientedBoxes.corners()[WL_CORNER_OF_OMNI[i]]`` (bit 0 x/front,
bit 1 y/left, bit 2 z/top): v0 back-top-right, v1 front-top-right, v2 front-bottom-right,
v3 back-bottom-right, v4..v7 the same on the left flank."""
# Heading along camera +x, up along camera -y (a level camera), so left is camera +z.
UPRIGHT_FACING_X = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
K = intrinsics(50.0, 50.0, 31.5, 23.5)
WIDTH, HEIGHT = 64, 48


def _cubercnn_verts(center, dims_whl, R):
    """cubercnn ``get_cuboid_verts_faces`` transcribed: local x = l, y = h, z = w,
    ``verts = R @ local + center``, v0..v3 at z = -w/2."""
    w, h, length = dims_whl
    local = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                      [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]]) * [length / 2, h / 2,
                                                                          w / 2]
    return local @ np.asarray(R).T + np.asarray(center)


def _is_ignore(anno, image_height):
    """cubercnn's ``is_ignore`` with Base.yaml's settings, reading keys as it does."""
    ignore = anno["behind_camera"]
    ignore |= not bool(anno["valid3D"])
    if ignore:
        return ignore
    ignore |= min(anno["dimensions"]) <= 0
    ignore |= anno["center_cam"][2] > 1e8
    ignore |= anno["lidar_pts"] == 0
    ignore |= anno["segmentation_pts"] == 0
    ignore |= anno["depth_error"] > 0.5
    x1, y1, x2, y2 = anno["bbox2D_proj"]
    ignore |= (y2 - y1) <= 0.05 * image_height
    ignore |= anno["truncation"] >= 0 and anno["truncation"] >= 0.33333333
    ignore |= anno["visibility"] >= 0 and anno["visibility"] <= 0.33333333
    return ignore


# -- conventions, on hand-built boxes ------------------------------------------------------


def test_axis_map_is_a_proper_rotation_onto_omni3d_axes():
    assert np.allclose(P @ P.T, np.eye(3)) and np.isclose(np.linalg.det(P), 1.0)
    assert np.array_equal(P @ [1, 0, 0], [1, 0, 0])   # Omni3D x (length) = front
    assert np.array_equal(P @ [0, 1, 0], [0, 0, -1])  # Omni3D y (height) points down
    assert np.array_equal(P @ [0, 0, 1], [0, 1, 0])   # Omni3D z (width) = left


# A level camera looking along world +y of a z-up world, and the camera frame itself as
# the world: the same upright box heading along camera +x.
_Z_UP_CAMERA = np.eye(4)
_Z_UP_CAMERA[:3, :3] = np.column_stack([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])


@pytest.mark.parametrize("cam2world, R_world", [
    (np.eye(4), UPRIGHT_FACING_X),
    (_Z_UP_CAMERA, np.eye(3)),
], ids=["camera-world", "z-up-world"])
def test_upright_box_heading_camera_x_has_known_corners(cam2world, R_world):
    center_cam = np.array([1.0, 2.0, 10.0])
    center_world = transform_points(cam2world, center_cam[None])[0]
    got_center, R_cam, corners = box_in_camera(center_world, np.array([4.0, 1.0, 2.0]),
                                               R_world, cam2world)
    assert np.allclose(got_center, center_cam)
    assert np.allclose(R_cam, np.eye(3))  # Omni3D's canonical pose: y column = camera +y
    front = [[-1, 1, 9.5], [3, 1, 9.5], [3, 3, 9.5], [-1, 3, 9.5]]  # TL, TR, BR, BL
    back = [[x, y, 10.5] for x, y, _ in front]
    assert np.allclose(corners, front + back)
    # The face v0..v3 is nearer the camera and is the animal's right flank (left = +z).


def test_pitched_camera_keeps_the_full_rotation():
    pitch = np.radians(-40.0)  # the gimbal tilted down: camera looks along world +y, down
    c, s = np.cos(pitch), np.sin(pitch)
    cam2world = np.eye(4)
    forward, down = np.array([0.0, c, s]), np.array([0.0, s, -c])
    cam2world[:3, :3] = np.column_stack([[1.0, 0, 0], down, forward])
    center, R_cam, corners = box_in_camera(forward * 20, np.array([3.0, 1.0, 2.0]), np.eye(3),
                                           cam2world)
    gravity_cam = cam2world[:3, :3].T @ [0, 0, -1.0]
    assert np.allclose(R_cam[:, 1], gravity_cam)  # height axis along gravity, not camera y
    assert np.isclose(np.linalg.det(R_cam), 1.0) and not np.allclose(R_cam, np.eye(3))
    assert np.allclose(corners, _cubercnn_verts(center, [1.0, 2.0, 3.0], R_cam))


def _write_video(path: Path, n_frames: int) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0,
                             (WIDTH, HEIGHT))
    for f in range(n_frames):
        writer.write(np.full((HEIGHT, WIDTH, 3), 40 * f + 20, np.uint8))
    writer.release()


def _video(tmp_path: Path, video_id: str, rows: list[dict]) -> VideoExport:
    """A hand-built video: identity cameras (a level camera), upright boxes facing +x."""
    path = tmp_path / f"{video_id}.mp4"
    _write_video(path, 3)
    cameras = {f: FrameCamera(f, f, f / 10, np.eye(4), K, np.array([0, -1.0, 0]), None, K)
               for f in range(3)}
    n = len(rows)
    boxes = OrientedBoxes.from_matrices(np.array([r["center"] for r in rows], float),
                                        np.array([r.get("dims", (2.0, 0.5, 1.0))
                                                  for r in rows]),
                                        np.repeat(UPRIGHT_FACING_X[None], n, axis=0))
    return VideoExport(
        video_id=video_id, path=path, width=WIDTH, height=HEIGHT, fps=10.0,
        layout=Cut3rLayout.for_frame(WIDTH, HEIGHT), cameras=cameras,
        frames=np.array([r["frame"] for r in rows]), track_ids=np.array([r["track"]
                                                                         for r in rows]),
        classes=[r["cls"] for r in rows], boxes=boxes, sources=["auto"] * n,
        reviewed=[None] * n, rles=[None] * n,
        bbox2d=np.array([r.get("mask", [np.nan] * 4) for r in rows], float),
        scores=np.full(n, np.nan),
        occlusion_pct=np.array([r.get("occlusion", np.nan) for r in rows], float))


@pytest.fixture
def hand_built(tmp_path):
    b = _video(tmp_path, "b", [
        {"frame": 0, "track": 1, "cls": "elephant", "center": [-0.3, 0, 10]},
        {"frame": 0, "track": 2, "cls": "zebra", "center": [0.3, 0, 10],
         "mask": [28, 20, 36, 27], "occlusion": 25.0},
        {"frame": 2, "track": 1, "cls": "elephant", "center": [6.2, 0, 10]},  # half out
    ])
    a = _video(tmp_path, "a", [
        {"frame": 1, "track": 4, "cls": "zebra", "center": [100.0, 0, 10]},  # off-image
        {"frame": 1, "track": 3, "cls": "zebra", "center": [0, 0, -5.0]},  # behind
    ])
    out = tmp_path / "out"
    result = export_omni3d(ExportSet([b, a], position=7), out, split="val", name="Hand")
    return result, json.loads((out / "Omni3D_Hand_val.json").read_text())


def test_ids_follow_video_frame_track_order_and_categories_sort_by_name(hand_built):
    result, data = hand_built
    assert (result.n_boxes, result.n_videos) == (5, 2)
    assert data["categories"] == [{"id": 1, "name": "elephant", "supercategory": "animal"},
                                  {"id": 2, "name": "zebra", "supercategory": "animal"}]
    assert [(i["id"], i["file_path"]) for i in data["images"]] == [
        (1, "images/a/000001.jpg"), (2, "images/b/000000.jpg"), (3, "images/b/000002.jpg")]
    anns = data["annotations"]
    assert [a["id"] for a in anns] == [1, 2, 3, 4, 5]
    assert [(a["image_id"], a["category_name"], a["category_id"]) for a in anns] == [
        (1, "zebra", 2), (1, "zebra", 2), (2, "elephant", 1), (2, "zebra", 2), (3, "elephant", 1)]
    assert [a["center_cam"][2] for a in anns[:2]] == [-5.0, 10.0]  # track 3, then 4
    assert sorted(p.relative_to(result.out_dir).as_posix() for p in result.files) == [
        "Omni3D_Hand_val.json", "images/a/000001.jpg", "images/b/000000.jpg",
        "images/b/000002.jpg"]
    image = cv2.imread(str(result.out_dir / "images/b/000002.jpg"))
    assert image.shape == (HEIGHT, WIDTH, 3) and abs(float(image.mean()) - 100) < 4


def test_unknowns_are_minus_one_and_boxes_follow_the_pixel_convention(hand_built):
    _, data = hand_built
    behind, off_image, elephant, zebra, half_out = data["annotations"]
    for a in data["annotations"]:
        assert (a["segmentation_pts"], a["lidar_pts"], a["depth_error"]) == (-1, -1, -1)
        assert a["valid3D"] is True and a["iscrowd"] == 0
    assert behind["behind_camera"] is True and behind["truncation"] == -1
    assert behind["bbox2D_proj"] == behind["bbox2D_trunc"] == behind["bbox"] == [-1] * 4
    assert behind["area"] == -1
    assert off_image["behind_camera"] is False and off_image["truncation"] == 1.0
    assert off_image["bbox2D_trunc"] == [-1] * 4 and off_image["bbox2D_proj"][0] > WIDTH
    assert elephant["bbox2D_tight"] == [-1] * 4 and elephant["visibility"] == -1
    assert elephant["bbox"] == [elephant["bbox2D_trunc"][0], elephant["bbox2D_trunc"][1],
                                pytest.approx(50 * 2.0 / 9.75, abs=1e-5),
                                pytest.approx(50 * 1.0 / 9.75, abs=1e-5)]
    assert zebra["bbox2D_tight"] == [27.5, 19.5, 35.5, 26.5]  # index ranges -> K's pixels
    assert zebra["bbox"] == [27.5, 19.5, 8.0, 7.0] and zebra["area"] == 56.0
    assert zebra["visibility"] == 0.75 and zebra["truncation"] == 0.0
    x1, y1, x2, y2 = half_out["bbox2D_proj"]
    assert half_out["bbox2D_trunc"] == [x1, y1, WIDTH - 0.5, y2]
    assert half_out["truncation"] == pytest.approx((x2 - WIDTH + 0.5) / (x2 - x1), abs=1e-5)
    assert 0 < half_out["truncation"] < 1
    assert [_is_ignore(a, HEIGHT) for a in data["annotations"]] == [True, True, False, False,
                                                                    True]


@pytest.fixture
def with_strays(tmp_path) -> ExportSet:
    """Frames 0, 1, 2 each with one exported zebra; frame 0 also holds five animals not
    exported (a lion box with a mask, a box without, a detection, a box partly behind the
    camera, a box off the image), frame 2 a detection."""
    video = _video(tmp_path, "s", [{"frame": f, "track": 1, "cls": "zebra",
                                    "center": [0.2 * f, 0, 10]} for f in range(3)])
    centers = [[-1.5, 0, 10], [1.5, 0, 10], [0, 0, 0.2], [100.0, 0, 10]]
    boxes = OrientedBoxes.from_matrices(np.array(centers), np.array([[2.0, 1.0, 1.0]] * 4),
                                        np.repeat(UPRIGHT_FACING_X[None], 4, axis=0))
    nan4 = [np.nan] * 4
    unlabelled = Unlabelled(
        np.array([0, 0, 0, 0, 0, 2]), ["lion", "zebra", "zebra", "zebra", "zebra", "zebra"],
        np.array([[28, 20, 36, 27], nan4, [2, 2, 6, 5], nan4, nan4, [50, 40, 60, 48]], float),
        np.array([0, 1, -1, 2, 3, -1]), boxes, np.array([25.0] + [np.nan] * 5))
    return ExportSet([dataclasses.replace(video, unlabelled=unlabelled)], position=3)


def test_animals_not_exported_become_ignore_annotations(with_strays, tmp_path):
    from pycocotools.coco import COCO

    result = export_omni3d(with_strays, tmp_path / "out")
    path = tmp_path / "out" / "Omni3D_WildLIFT_train.json"
    data = json.loads(path.read_text())
    assert [c["name"] for c in data["categories"]] == ["lion", "zebra"]
    anns = data["annotations"]
    assert [(a["image_id"], a["iscrowd"], a["valid3D"]) for a in anns] == [
        (1, 0, True), (1, 1, False), (1, 1, False), (1, 1, False), (1, 1, False),
        (2, 0, True), (3, 0, True), (3, 1, False)]  # boxes first, the off-image one gone
    assert (result.n_boxes, result.n_ignored, result.n_skipped_frames) == (3, 5, 0)
    ignores = [a for a in anns if a["iscrowd"]]
    for a in ignores:  # cubercnn and COCO both ignore them, over their region
        assert _is_ignore(a, HEIGHT) and set(IS_IGNORE_KEYS) <= set(a)
        x1, y1, x2, y2 = a["bbox2D_proj"]
        assert -0.5 <= x1 < x2 <= WIDTH - 0.5 or a["bbox2D_tight"][0] != -1
        assert a["bbox"][2] > 0 and a["area"] == pytest.approx(a["bbox"][2] * a["bbox"][3])
    lion, unmasked, detection, behind, late = ignores
    assert lion["category_name"] == "lion" and lion["category_id"] == 1
    assert lion["bbox2D_tight"] == [27.5, 19.5, 35.5, 26.5]
    assert lion["bbox"] == [27.5, 19.5, 8.0, 7.0] and lion["visibility"] == 0.75
    assert lion["center_cam"] == [-1.5, 0.0, 10.0] and lion["dimensions"] == [1.0, 1.0, 2.0]
    assert lion["bbox2D_proj"] != lion["bbox2D_tight"]  # the box's own projection
    assert unmasked["bbox2D_tight"] == [-1] * 4
    x1, y1, x2, y2 = unmasked["bbox2D_trunc"]
    assert unmasked["bbox"] == [x1, y1, pytest.approx(x2 - x1), pytest.approx(y2 - y1)]
    # A detection has no 3D values; its mask box stands in for every 2D box.
    assert detection["bbox2D_tight"] == detection["bbox2D_proj"] == detection[
        "bbox2D_trunc"] == [1.5, 1.5, 5.5, 4.5]
    assert detection["center_cam"] == [-1, -1, -1] and detection["dimensions"] == [-1] * 3
    assert detection["bbox3D_cam"] == [[-1, -1, -1]] * 8 and detection["visibility"] == -1
    # Partly behind the camera: no projection, so the part in front stands in.
    assert behind["behind_camera"] is True and behind["bbox2D_proj"] == behind["bbox2D_trunc"]
    assert behind["bbox2D_proj"] == [behind["bbox"][0], behind["bbox"][1],
                                     pytest.approx(behind["bbox"][0] + behind["bbox"][2]),
                                     pytest.approx(behind["bbox"][1] + behind["bbox"][3])]
    assert late["bbox2D_tight"] == [49.5, 39.5, 59.5, 47.5]
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO(str(path))
    assert coco.getAnnIds(iscrowd=True) == [a["id"] for a in ignores]
    assert coco.getAnnIds(iscrowd=False) == [a["id"] for a in anns if not a["iscrowd"]]


def test_skip_frame_leaves_out_images_with_animals_not_exported(with_strays, tmp_path):
    result = export_omni3d(with_strays, tmp_path / "out", unlabelled="skip-frame")
    data = json.loads((tmp_path / "out" / "Omni3D_WildLIFT_train.json").read_text())
    assert [i["file_path"] for i in data["images"]] == ["images/s/000001.jpg"]
    assert [(a["image_id"], a["iscrowd"]) for a in data["annotations"]] == [(1, 0)]
    assert [c["name"] for c in data["categories"]] == ["zebra"]
    assert (result.n_boxes, result.n_ignored, result.n_skipped_frames) == (1, 0, 2)
    assert sorted(p.relative_to(result.out_dir).as_posix() for p in result.files) == [
        "Omni3D_WildLIFT_train.json", "images/s/000001.jpg"]
    with pytest.raises(InputError, match="--unlabelled 'never'"):
        export_omni3d(with_strays, tmp_path / "bad", unlabelled="never")
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("kwargs", [{"split": "a/b"}, {"name": ""}, {"name": "x y"}])
def test_bad_names_are_refused(tmp_path, kwargs):
    with pytest.raises(InputError):
        export_omni3d(ExportSet([], 0), tmp_path / "out", **kwargs)


def test_dumps_rounds_and_sorts():
    assert dumps({"b": [1.23456789, -0.0000001], "a": np.float64(2.0)}) == \
        '{"a":2.0,"b":[1.234568,0.0]}'


# -- the survey store ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def export(survey, tmp_path_factory):
    data = load_export(survey.store)
    out = tmp_path_factory.mktemp("omni3d") / "out"
    result = export_omni3d(data, out)
    path = out / "Omni3D_WildLIFT_train.json"
    return data, result, path, json.loads(path.read_text())


@pytest.mark.slow
def test_pycocotools_loads_it(export):
    from pycocotools.coco import COCO

    data, result, path, _ = export
    coco = COCO(str(path))
    image_ids = coco.getImgIds()
    assert image_ids == list(range(1, len(image_ids) + 1))
    ann_ids = coco.getAnnIds()
    assert len(ann_ids) == data.n_boxes == result.n_boxes > 0
    cat_names = {c["name"] for c in coco.loadCats(coco.getCatIds())}
    assert cat_names == set(data.videos[0].classes)
    for ann in coco.loadAnns(ann_ids):
        image = coco.loadImgs(ann["image_id"])[0]
        assert coco.loadCats(ann["category_id"])[0]["name"] == ann["category_name"]
        assert (result.out_dir / image["file_path"]).is_file()
    for image in coco.loadImgs(image_ids):
        assert coco.getAnnIds(imgIds=image["id"])
        pixels = cv2.imread(str(result.out_dir / image["file_path"]))
        assert pixels.shape == (image["height"], image["width"], 3)
    frames = {(v.video_id, int(f)) for v in data.videos for f in v.frames}
    assert len(image_ids) == len(frames) == len(result.files) - 1


@pytest.mark.slow
def test_geometry_matches_our_projection_of_the_world_boxes(export):
    data, _, _, dataset = export
    (video,) = data.videos
    anns = dataset["annotations"]
    images = {i["id"]: i for i in dataset["images"]}
    assert len(anns) == len(video.frames)
    world_corners = video.boxes.corners()
    for k, a in enumerate(anns):  # rows are already (frame, track) ordered
        camera = video.cameras[int(video.frames[k])]
        v = np.array(a["bbox3D_cam"])
        w, h, length = a["dimensions"]
        R = np.array(a["R_cam"])
        assert np.allclose(v.mean(0), a["center_cam"], atol=1e-5)
        assert np.isclose(np.linalg.norm(v[1] - v[0]), length, atol=1e-5)
        assert np.isclose(np.linalg.norm(v[3] - v[0]), h, atol=1e-5)
        assert np.isclose(np.linalg.norm(v[4] - v[0]), w, atol=1e-5)
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-5)
        assert np.isclose(np.linalg.det(R), 1.0, atol=1e-5)
        assert np.allclose(_cubercnn_verts(a["center_cam"], a["dimensions"], R), v, atol=1e-5)
        assert np.allclose([length, w, h], video.boxes.dims[k], atol=1e-5)
        # pixels: K applied to bbox3D_cam == our projection of the world corners, in order
        uv_ours, _ = project(world_corners[k][WL_CORNER_OF_OMNI], camera.cam2world,
                             camera.K)
        K_image = np.array(images[a["image_id"]]["K"])
        uv = v @ K_image.T
        uv = uv[:, :2] / uv[:, 2:]
        assert np.abs(uv - uv_ours).max() < 0.5
        assert np.allclose(a["bbox2D_proj"], [*uv_ours.min(0), *uv_ours.max(0)], atol=1e-3)
        # the heading runs v0 -> v1, the left v0 -> v4, down v0 -> v3
        R_cam_wl = camera.cam2world[:3, :3].T @ video.boxes.rotation[k]
        assert np.allclose((v[1] - v[0]) / length, R_cam_wl[:, 0], atol=1e-4)
        assert np.allclose((v[4] - v[0]) / w, R_cam_wl[:, 1], atol=1e-4)
        assert np.allclose((v[3] - v[0]) / h, -R_cam_wl[:, 2], atol=1e-4)


@pytest.mark.slow
def test_upright_boxes_have_their_height_axis_along_gravity(export):
    data, _, _, dataset = export
    (video,) = data.videos
    for k, a in enumerate(dataset["annotations"]):
        camera = video.cameras[int(video.frames[k])]
        down_cam = -(camera.cam2world[:3, :3].T @ camera.up_world)
        assert np.allclose(np.array(a["R_cam"])[:, 1], down_cam, atol=1e-5)
        assert down_cam[1] > 0  # the drone's camera: gravity points down the image


@pytest.mark.slow
def test_every_key_cubercnn_reads_is_there_and_unknowns_are_minus_one(export):
    _, _, _, dataset = export
    assert set(dataset) == {"info", "images", "categories", "annotations"}
    assert set(dataset["info"]) == {"id", "source", "name", "split", "version", "url"}
    assert "reconstruction units" in dataset["info"]["source"]
    for image in dataset["images"]:
        assert set(image) == {"id", "dataset_id", "width", "height", "file_path", "K",
                              "src_90_rotate", "src_flagged"}
        assert (image["src_90_rotate"], image["src_flagged"]) == (0, False)
    heights = {i["id"]: i["height"] for i in dataset["images"]}
    for a in dataset["annotations"]:
        assert set(IS_IGNORE_KEYS) <= set(a)
        assert {"id", "image_id", "category_id", "category_name", "bbox2D_tight",
                "bbox2D_proj", "bbox2D_trunc", "bbox3D_cam", "R_cam", "bbox", "area",
                "iscrowd"} <= set(a)
        assert (a["lidar_pts"], a["segmentation_pts"], a["depth_error"]) == (-1, -1, -1)
        assert a["visibility"] == -1 or 0 <= a["visibility"] <= 1
        assert a["truncation"] == -1 or 0 <= a["truncation"] <= 1
        for key in ("bbox2D_tight", "bbox2D_proj", "bbox2D_trunc"):
            box = a[key]
            assert box == [-1] * 4 or (box[2] > box[0] and box[3] > box[1])
        assert a["bbox"][2] > 0 and a["area"] == pytest.approx(a["bbox"][2] * a["bbox"][3])
        assert not a["behind_camera"] and a["valid3D"]
        _is_ignore(a, heights[a["image_id"]])  # reads every key as cubercnn does


def _first_images(dataset: dict, n: int = 2) -> dict:
    images = dataset["images"][:n]
    ids = {i["id"] for i in images}
    return dict(dataset, images=images,
                annotations=[a for a in dataset["annotations"] if a["image_id"] in ids])


def _assert_close(got, want, where="$"):
    if isinstance(want, dict):
        assert isinstance(got, dict) and sorted(got) == sorted(want), where
        for key in want:
            _assert_close(got[key], want[key], f"{where}.{key}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            _assert_close(g, w, f"{where}[{i}]")
    elif isinstance(want, float) and not isinstance(want, bool):
        assert got == pytest.approx(want, abs=1e-5), where
    else:
        assert got == want and type(got) is type(want), where


@pytest.mark.slow
def test_golden_file(export):
    _, _, _, dataset = export
    got = _first_images(dataset)
    if os.environ.get("WILDLIFT_UPDATE_GOLDEN") == "1":
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        GOLDEN.write_text(json.dumps(got, sort_keys=True, indent=1) + "\n")
    if not GOLDEN.exists():
        pytest.fail(f"no golden file {GOLDEN}: run with WILDLIFT_UPDATE_GOLDEN=1")
    _assert_close(got, json.loads(GOLDEN.read_text()))


@pytest.mark.slow
def test_two_exports_give_identical_bytes(export, tmp_path):
    data, first, _, _ = export
    second = export_omni3d(data, tmp_path / "again")
    names = [p.relative_to(first.out_dir) for p in first.files]
    assert names == [p.relative_to(second.out_dir) for p in second.files]
    for name in names:
        assert (first.out_dir / name).read_bytes() == (second.out_dir / name).read_bytes()


@pytest.mark.slow
def test_a_non_empty_out_dir_is_refused(export, tmp_path):
    data = export[0]
    (tmp_path / "old.txt").write_text("x")
    with pytest.raises(InputError, match="not an empty folder"):
        export_omni3d(data, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.txt"]


def test_corner_signs_are_cubercnns():
    assert np.allclose(_cubercnn_verts([0, 0, 0], [2.0, 4.0, 6.0], np.eye(3)),
                       CORNER_SIGNS * [3.0, 2.0, 1.0])


def _coco_ap(dataset: dict, detections: list[dict], folder: Path) -> float:
    """pycocotools' bbox AP (IoU 0.5:0.95, all areas) of ``detections`` on ``dataset``."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    path = folder / f"gt-{len(list(folder.iterdir()))}.json"
    path.write_text(json.dumps(dataset))
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(path))
        evaluation = COCOeval(gt, gt.loadRes(detections), "bbox")
        evaluation.evaluate()
        evaluation.accumulate()
        evaluation.summarize()
    return float(evaluation.stats[0])


@pytest.mark.slow
def test_a_detector_that_finds_the_animals_not_exported_is_not_penalised(survey, tmp_path):
    """COCO's evaluation of an --only-reviewed export: a detector that finds every animal
    (the exported ones with a lower score than the others) is perfect, because the animals
    not exported are ignore regions; without them, its best detections would be false."""
    result = export_omni3d(load_export(survey.store, only_reviewed=True), tmp_path / "out")
    dataset = json.loads((tmp_path / "out" / "Omni3D_WildLIFT_train.json").read_text())
    anns = dataset["annotations"]
    assert (result.n_boxes, result.n_ignored) == (2, 12)
    assert sum(not a["iscrowd"] for a in anns) == 2 and sum(a["iscrowd"] for a in anns) == 12
    assert all(a["valid3D"] is not bool(a["iscrowd"]) for a in anns)
    found = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
              "score": 0.5 if not a["iscrowd"] else 0.9} for a in anns]
    folder = tmp_path / "eval"
    folder.mkdir()
    assert _coco_ap(dataset, found, folder) == pytest.approx(1.0)
    unmarked = dict(dataset, annotations=[a for a in anns if not a["iscrowd"]])
    assert _coco_ap(unmarked, found, folder) < 0.5
