"""The KITTI 3D object export, read back the way KITTI's tools read it: Datumaro's parser, an
OpenPCDet-style reader (calib by line index, labels split on single spaces, OpenPCDet's
corners), and hand-built scenes with known answers."""

from __future__ import annotations

import math
import os
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exporters.kitti import (
    CALIB_KEYS,
    box_object,
    export_kitti,
    frame_up_cam,
    projection_matrix,
    rectification,
)
from exporters.source import ExportSet, FrameCamera, Unlabelled, VideoExport, load_export
from wildlift.errors import InputError
from wildlift.geometry import OrientedBoxes, intrinsics, invert_pose, project
from wildlift.io.cut3r import Cut3rLayout
from wildlift.rt.video import SampledFrame, read_frames
from wildlift.service import open_for_reading

GOLDEN = Path(__file__).parent / "golden" / "kitti"
W, H = 64, 48
K_SMALL = intrinsics(50.0, 50.0, 31.5, 23.5)
UP_LEVEL = np.array([0.0, -1.0, 0.0])
"""World up when the world is a level OpenCV camera frame (y down)."""


# --- readers written the way OpenPCDet reads KITTI -------------------------------------------

def read_calib(path: Path) -> dict[str, np.ndarray]:
    """``pcdet/utils/calibration_kitti.py``: by line index, ``split(' ')``, float32."""
    with open(path) as f:
        lines = f.readlines()
    P2 = np.array(lines[2].strip().split(" ")[1:], dtype=np.float32).reshape(3, 4)
    P3 = np.array(lines[3].strip().split(" ")[1:], dtype=np.float32).reshape(3, 4)
    R0 = np.array(lines[4].strip().split(" ")[1:], dtype=np.float32).reshape(3, 3)
    Tr = np.array(lines[5].strip().split(" ")[1:], dtype=np.float32).reshape(3, 4)
    return {"P2": P2.astype(float), "P3": P3.astype(float), "R0": R0.astype(float),
            "Tr_velo2cam": Tr.astype(float)}


def read_label_line(line: str) -> dict:
    """``pcdet/utils/object3d_kitti.py`` (``Object3d``) plus kitti_common's int occlusion."""
    label = line.strip().split(" ")
    assert len(label) == 15, line
    return {"type": label[0], "truncation": float(label[1]), "occlusion": int(label[2]),
            "alpha": float(label[3]), "box2d": np.array([float(v) for v in label[4:8]]),
            "h": float(label[8]), "w": float(label[9]), "l": float(label[10]),
            "loc": np.array([float(v) for v in label[11:14]]), "ry": float(label[14])}


def read_labels(path: Path) -> list[dict]:
    with open(path) as f:
        return [read_label_line(line) for line in f.readlines()]


def corners3d(obj: dict) -> np.ndarray:
    """``Object3d.generate_corners3d``: (8, 3) rectified coordinates."""
    ln, h, w, ry = obj["l"], obj["h"], obj["w"], obj["ry"]
    x_corners = [ln / 2, ln / 2, -ln / 2, -ln / 2, ln / 2, ln / 2, -ln / 2, -ln / 2]
    y_corners = [0, 0, 0, 0, -h, -h, -h, -h]
    z_corners = [w / 2, -w / 2, -w / 2, w / 2, w / 2, -w / 2, -w / 2, w / 2]
    R = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    return np.dot(R, np.vstack([x_corners, y_corners, z_corners])).T + obj["loc"]


def _pad(M: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:M.shape[0], :M.shape[1]] = M
    return out


def project_velo(calib: dict, points: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of points (N, 3) through ``P2 · R0_rect · Tr_velo_to_cam``."""
    P = calib["P2"] @ _pad(calib["R0"]) @ _pad(calib["Tr_velo2cam"])
    x = np.c_[points, np.ones(len(points))] @ P.T
    return x[:, :2] / x[:, 2:3]


def project_rect(calib: dict, points_rect: np.ndarray) -> np.ndarray:
    """``Calibration.rect_to_img``: rectified points through P2."""
    x = np.c_[points_rect, np.ones(len(points_rect))] @ calib["P2"].T
    return x[:, :2] / x[:, 2:3]


def rect_to_velo(calib: dict, points_rect: np.ndarray) -> np.ndarray:
    """``Calibration.rect_to_lidar``: back through R0_rect and Tr_velo_to_cam."""
    ref = points_rect @ np.linalg.inv(calib["R0"]).T
    T = np.linalg.inv(_pad(calib["Tr_velo2cam"]))
    return ref @ T[:3, :3].T + T[:3, 3]


def match_corners(ours: np.ndarray, theirs: np.ndarray) -> float:
    """The largest distance between two sets of 8 points, each matched to its nearest (the
    match must be one-to-one)."""
    d = np.linalg.norm(ours[:, None] - theirs[None], axis=2)
    assert len(set(d.argmin(axis=0))) == 8, d
    return float(d.min(axis=0).max())


# --- hand-built scenes -----------------------------------------------------------------------

def _video_file(path: Path, n: int) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 5.0, (W, H))
    assert writer.isOpened()
    for i in range(n):
        frame = np.zeros((H, W, 3), np.uint8)
        frame[:, : 8 * (i + 1)] = (40 * i, 200, 255 - 40 * i)
        writer.write(frame)
    writer.release()
    return path


def _pitched(pitch_deg: float, roll_deg: float = 0.0, yaw_deg: float = 0.0,
             at=(0.0, 0.0, 0.0)) -> np.ndarray:
    """cam2world (4, 4) in a level world (x right, y down, z forward): the camera turned by
    yaw about world y, pitched down by ``pitch_deg`` and rolled about its forward axis."""
    def rot(axis: int, a: float) -> np.ndarray:
        c, s = math.cos(a), math.sin(a)
        i, j = [k for k in range(3) if k != axis]
        R = np.eye(3)
        R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
        return R

    T = np.eye(4)
    # Pitching down turns forward (+z) toward +y (down): a rotation about x.
    T[:3, :3] = (rot(1, -math.radians(yaw_deg)) @ rot(0, -math.radians(pitch_deg))
                 @ rot(2, math.radians(roll_deg)))
    T[:3, 3] = at
    return T


def _upright(center, dims, heading_world) -> OrientedBoxes:
    """Boxes with top = level-world up and x = the given horizontal headings."""
    x = np.asarray(heading_world, float).reshape(-1, 3)
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    z = np.broadcast_to(UP_LEVEL, x.shape)
    y = np.cross(z, x)
    return OrientedBoxes.from_matrices(np.reshape(center, (-1, 3)), np.reshape(dims, (-1, 3)),
                                       np.stack([x, y, z], axis=2))


def _export_set(video: Path, cam2world: dict[int, np.ndarray], rows: list[tuple],
                up: np.ndarray | None = UP_LEVEL, masks: list | None = None,
                unlabelled: Unlabelled | None = None) -> ExportSet:
    """One video; ``rows``: (frame, track, class, center, dims, heading, occlusion_pct);
    ``masks`` each row's mask box (None: no masks)."""
    cameras = {f: FrameCamera(f, f, f / 5.0, T, K_SMALL, None if up is None else up, None,
                              K_SMALL) for f, T in cam2world.items()}
    boxes = _upright([r[3] for r in rows], [r[4] for r in rows], [r[5] for r in rows])
    n = len(rows)
    return ExportSet([VideoExport(
        video_id="v1", path=video, width=W, height=H, fps=5.0,
        layout=Cut3rLayout.for_frame(W, H), cameras=cameras,
        frames=np.array([r[0] for r in rows]), track_ids=np.array([r[1] for r in rows]),
        classes=[r[2] for r in rows], boxes=boxes, sources=["auto"] * n, reviewed=[None] * n,
        rles=[None] * n, scores=np.full(n, np.nan),
        bbox2d=np.array(masks, float) if masks is not None else np.full((n, 4), np.nan),
        occlusion_pct=np.array([r[6] for r in rows], float),
        unlabelled=unlabelled if unlabelled is not None else Unlabelled.empty())], position=0)


@pytest.fixture
def hand_built(tmp_path) -> ExportSet:
    video = _video_file(tmp_path / "v.mp4", 4)
    eye = np.eye(4)
    return _export_set(video, {0: eye, 1: eye, 2: eye, 3: eye}, [
        (0, 1, "zebra", [1.0, 0.5, 10.0], [2.0, 1.0, 1.5], [1, 0, 0], 5.0),
        (0, 2, "plains zebra", [-1.0, 0.0, 8.0], [2.4, 0.8, 1.6], [0, 0, 1], 20.0),
        (0, 3, "zebra", [0.0, 0.0, -5.0], [2.0, 1.0, 1.5], [1, 0, 0], 0.0),
        (1, 1, "zebra", [0.5, 0.2, 12.0], [2.0, 1.0, 1.5], [-1, 0, 0], 50.0),
        (1, 2, "giraffe", [-0.5, 0.0, 9.0], [1.0, 0.5, 4.0], [0, 0, -1], np.nan),
        (2, 1, "zebra", [0.0, 0.0, -3.0], [2.0, 1.0, 1.5], [1, 0, 0], 0.0),
    ])


def test_conventions_on_a_hand_built_scene(hand_built, tmp_path):
    out = tmp_path / "kitti"
    result = export_kitti(hand_built, out, store_path=tmp_path / "no-store")
    root = out / "training"
    assert sorted(p.name for p in (root / "label_2").iterdir()) == ["000000.txt", "000001.txt"]
    assert sorted(p.name for p in (root / "calib").iterdir()) == ["000000.txt", "000001.txt"]
    assert sorted(p.name for p in (root / "image_2").iterdir()) == ["000000.png", "000001.png"]
    assert (root / "mapping.csv").read_text() == (
        "index,video_id,frame,source_frame\n000000,v1,0,0\n000001,v1,1,1\n")
    assert (result.n_boxes, result.n_videos, result.n_behind, result.n_outside) == (4, 1, 2, 0)
    assert result.max_tilt_deg < 1e-6

    for name in ("000000", "000001"):
        for line in (root / "label_2" / f"{name}.txt").read_text().splitlines():
            assert line == " ".join(line.split()) and len(line.split(" ")) == 15
            assert re.fullmatch(r"[0-3]", line.split(" ")[2])
        calib_lines = (root / "calib" / f"{name}.txt").read_text().splitlines()
        assert [c.split(":")[0] for c in calib_lines] == list(CALIB_KEYS)
        for c in calib_lines:
            assert c == " ".join(c.split())
        assert [len(c.split(" ")) - 1 for c in calib_lines] == [12, 12, 12, 12, 9, 12, 12]

    a, b = read_labels(root / "label_2" / "000000.txt")
    assert (a["type"], b["type"]) == ("zebra", "plains_zebra")
    assert a["ry"] == 0.0  # facing camera +x
    assert b["ry"] == pytest.approx(-math.pi / 2, abs=1e-6)  # facing away along +z
    assert (a["h"], a["w"], a["l"]) == (1.5, 1.0, 2.0)
    np.testing.assert_allclose(a["loc"], [1.0, 0.5 + 0.75, 10.0])  # bottom centre (y down)
    np.testing.assert_allclose(b["loc"], [-1.0, 0.8, 8.0])
    assert a["alpha"] == pytest.approx(0.0 - math.atan2(1.0, 10.0), abs=1e-6)
    assert b["alpha"] == pytest.approx(-math.pi / 2 - math.atan2(-1.0, 8.0), abs=1e-6)
    assert (a["occlusion"], b["occlusion"]) == (0, 1)
    c, d = read_labels(root / "label_2" / "000001.txt")
    assert (c["occlusion"], d["occlusion"]) == (2, 3)
    assert abs(c["ry"]) == pytest.approx(math.pi, abs=1e-6)  # facing camera -x
    assert d["ry"] == pytest.approx(math.pi / 2, abs=1e-6)
    for obj in (a, b, c, d):
        assert -math.pi <= obj["alpha"] <= math.pi and -math.pi <= obj["ry"] <= math.pi
        assert obj["truncation"] == 0.0  # all four lie inside the 64 x 48 image

    calib = read_calib(root / "calib" / "000000.txt")
    np.testing.assert_allclose(calib["R0"], np.eye(3))
    np.testing.assert_allclose(calib["P2"], np.c_[K_SMALL, np.zeros(3)], atol=1e-5)
    lines = (root / "calib" / "000000.txt").read_text().splitlines()
    assert lines[-2] == lines[-1].replace("Tr_imu_to_velo", "Tr_velo_to_cam")
    assert lines[0].split(" ")[1:] == lines[2].split(" ")[1:] == lines[3].split(" ")[1:]

    frames = [SampledFrame(f, f, f / 5.0) for f in (0, 1)]
    for name, decoded in zip(("000000", "000001"), read_frames(hand_built.videos[0].path,
                                                               frames), strict=True):
        png = cv2.imread(str(root / "image_2" / f"{name}.png"))
        np.testing.assert_array_equal(png, cv2.cvtColor(decoded.rgb, cv2.COLOR_RGB2BGR))


def test_truncation_and_clipped_bbox(tmp_path):
    video = _video_file(tmp_path / "v.mp4", 1)
    data = _export_set(video, {0: np.eye(4)}, [
        (0, 1, "zebra", [2.0, 0.0, 5.0], [2.0, 1.0, 1.0], [1, 0, 0], 0.0),  # runs off the right
        (0, 2, "zebra", [40.0, 0.0, 5.0], [2.0, 1.0, 1.0], [1, 0, 0], 0.0),  # wholly outside
    ])
    result = export_kitti(data, tmp_path / "out", store_path=tmp_path)
    (obj,) = read_labels(tmp_path / "out" / "training" / "label_2" / "000000.txt")
    assert result.n_outside == 1
    uv, _ = project(data.videos[0].boxes[0].corners()[0], np.eye(4), K_SMALL)
    x1, y1, x2, y2 = uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()
    assert x2 > W - 1
    np.testing.assert_allclose(obj["box2d"], [x1, y1, W - 1, y2], atol=0.006)
    inside = (W - 1 - x1) * (y2 - y1) / ((x2 - x1) * (y2 - y1))
    assert obj["truncation"] == pytest.approx(1 - inside, abs=0.006)


def test_a_pitched_camera_is_rectified_to_gravity(tmp_path):
    video = _video_file(tmp_path / "v.mp4", 1)
    T = _pitched(35.0)
    center = T[:3, :3] @ [0.3, 0.1, 9.0]  # in view
    data = _export_set(video, {0: T}, [(0, 1, "rhino", center, [3.0, 1.5, 1.6], [0, 0, 1], 0.0)])
    export_kitti(data, tmp_path / "out", store_path=tmp_path)
    calib = read_calib(tmp_path / "out" / "training" / "calib" / "000000.txt")
    # The rectified frame is the level world here (same origin): R0_rect = R_cam2world.
    np.testing.assert_allclose(calib["R0"], T[:3, :3], atol=1e-6)
    np.testing.assert_allclose(calib["P2"] @ _pad(calib["R0"]), np.c_[K_SMALL, np.zeros(3)],
                               atol=1e-4)
    (obj,) = read_labels(tmp_path / "out" / "training" / "label_2" / "000000.txt")
    np.testing.assert_allclose(obj["loc"], center + [0, 0.8, 0], atol=1e-6)
    assert obj["ry"] == pytest.approx(-math.pi / 2, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(yaw=st.floats(-math.pi, math.pi), pitch=st.floats(1.0, 70.0),
       roll=st.floats(-10.0, 10.0), cam_yaw=st.floats(-180.0, 180.0),
       along=st.floats(6.0, 30.0), across=st.floats(-0.05, 0.05))
def test_heading_round_trips_through_the_label(yaw, pitch, roll, cam_yaw, along, across):
    """A box with a known world yaw, seen by a pitched and rolled camera: the label's
    rotation_y gives back its heading, and OpenPCDet's corners project onto ours."""
    T = _pitched(pitch, roll, cam_yaw, at=(3.0, -20.0, 1.0))
    center = T[:3, :3] @ np.array([across * along, across * along, along]) + T[:3, 3]
    heading = [math.cos(yaw), 0.0, math.sin(yaw)]
    box = _upright(center, [2.5, 1.0, 1.4], heading)
    camera = FrameCamera(0, 0, 0.0, T, K_SMALL, UP_LEVEL, None, K_SMALL)
    R0 = rectification(frame_up_cam(camera, box))
    world2cam = invert_pose(T)
    obj, why = box_object(box, world2cam, R0, K_SMALL, 4000, 4000, "rhino", 0.0)
    assert why == ""
    label = read_label_line(obj.line())
    d_rect = np.array([math.cos(label["ry"]), 0.0, -math.sin(label["ry"])])
    d_world = T[:3, :3] @ R0.T @ d_rect
    np.testing.assert_allclose(d_world, heading, atol=1e-5)
    P2 = projection_matrix(K_SMALL, R0)
    x = np.c_[corners3d(label), np.ones(8)] @ P2.T
    ours, _ = project(box.corners()[0], T, K_SMALL)
    assert match_corners(ours, x[:, :2] / x[:, 2:3]) < 0.01


def test_rectification_frames():
    up = np.array([0.0, -0.6, -0.8])  # a camera pitched down 53 degrees
    R0 = rectification(up)
    np.testing.assert_allclose(R0 @ R0.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R0) == pytest.approx(1.0)
    np.testing.assert_allclose(R0 @ up, [0, -1, 0], atol=1e-12)
    forward = R0 @ [0, 0, 1]
    assert forward[0] == pytest.approx(0.0) and forward[2] > 0  # forward stays ahead
    # Straight down: the image's up becomes the rectified forward.
    np.testing.assert_allclose(rectification(np.array([0.0, 0.0, -1.0])) @ [0, -1, 0],
                               [0, 0, 1], atol=1e-12)
    np.testing.assert_array_equal(rectification(None), np.eye(3))


def test_without_telemetry_the_boxes_give_up(tmp_path):
    T = _pitched(30.0)
    boxes = _upright([[0, 0, 10], [1, 0, 12]], [[2, 1, 1]] * 2, [[1, 0, 0], [0, 0, 1]])
    camera = FrameCamera(0, 0, 0.0, T, K_SMALL, None, None, K_SMALL)
    np.testing.assert_allclose(rectification(frame_up_cam(camera, boxes)), T[:3, :3],
                               atol=1e-12)
    flipped = OrientedBoxes.from_matrices([[0, 0, 10], [0, 0, 11]], [[2, 1, 1]] * 2,
                                          [np.eye(3), np.diag([1.0, -1.0, -1.0])])
    assert frame_up_cam(camera, flipped) is None  # tops cancel: identity rectification
    video = _video_file(tmp_path / "v.mp4", 1)
    data = _export_set(video, {0: T}, [(0, 1, "rhino", T[:3, :3] @ [0, 0, 9.0], [3, 1.5, 1.6],
                                        [0, 0, 1], 0.0)], up=None)
    export_kitti(data, tmp_path / "out", store_path=tmp_path)
    calib = read_calib(tmp_path / "out" / "training" / "calib" / "000000.txt")
    np.testing.assert_allclose(calib["R0"], T[:3, :3], atol=1e-6)


def _dontcare(obj: dict) -> bool:
    """A label line read as KITTI's DontCare: its type and the placeholders of its files."""
    return (obj["type"] == "DontCare" and (obj["truncation"], obj["occlusion"], obj["alpha"])
            == (-1, -1, -10) and (obj["h"], obj["w"], obj["l"]) == (-1, -1, -1)
            and list(obj["loc"]) == [-1000] * 3 and obj["ry"] == -10)


@pytest.fixture
def with_strays(tmp_path) -> ExportSet:
    """Frame 0: a written box, a box behind the camera that has a mask, and four animals
    not exported (a box with a mask, one without, a detection, a box off the image);
    frame 1: one box and nothing else."""
    video = _video_file(tmp_path / "v.mp4", 2)
    left_out = _upright([[0.0, -0.5, 9.0], [-1.0, 0.0, 8.0], [40.0, 0.0, 5.0]],
                        [[2.0, 1.0, 1.5], [2.4, 0.8, 1.6], [2.0, 1.0, 1.0]], [[1, 0, 0]] * 3)
    nan4 = [np.nan] * 4
    unlabelled = Unlabelled(np.array([0, 0, 0, 0]), ["zebra", "zebra", "lion", "zebra"],
                            np.array([[10, 12, 20, 30], nan4, [0, 0, 5, 4], nan4], float),
                            np.array([0, 1, -1, 2]), left_out, np.full(4, np.nan))
    return _export_set(video, {0: np.eye(4), 1: np.eye(4)}, [
        (0, 1, "zebra", [1.0, 0.5, 10.0], [2.0, 1.0, 1.5], [1, 0, 0], 5.0),
        (0, 3, "zebra", [0.0, 0.0, -5.0], [2.0, 1.0, 1.5], [1, 0, 0], 0.0),
        (1, 1, "zebra", [0.5, 0.2, 12.0], [2.0, 1.0, 1.5], [-1, 0, 0], 50.0),
    ], masks=[nan4, [40, 10, 50, 20], nan4], unlabelled=unlabelled)


def test_animals_not_exported_become_dontcare_lines(with_strays, tmp_path):
    result = export_kitti(with_strays, tmp_path / "out", store_path=tmp_path)
    root = tmp_path / "out" / "training"
    zebra, *dontcare = read_labels(root / "label_2" / "000000.txt")
    assert zebra["type"] == "zebra" and all(_dontcare(d) for d in dontcare)
    projected, _ = project(with_strays.videos[0].unlabelled.boxes[1].corners()[0], np.eye(4),
                           K_SMALL)
    x1, y1 = projected.min(axis=0)
    x2, y2 = projected.max(axis=0)
    assert 0 < x1 and x2 < W - 1 and 0 < y1 and y2 < H - 1  # wholly in the image
    np.testing.assert_allclose([d["box2d"] for d in dontcare], [
        [39.5, 9.5, 49.5, 19.5],  # the box behind the camera, by its mask
        [9.5, 11.5, 19.5, 29.5],  # the left-out box's mask, at the pixels' edges
        [x1, y1, x2, y2],  # the box without a mask, projected
        [0.0, 0.0, 4.5, 3.5],  # the detection's mask, clipped to the image
    ], atol=0.006)  # the box off the image has no region
    (only,) = read_labels(root / "label_2" / "000001.txt")
    assert only["type"] == "zebra"
    assert (result.n_boxes, result.n_ignored, result.n_skipped_frames) == (2, 4, 0)
    assert (result.n_behind, result.n_outside) == (1, 0)


def test_skip_frame_leaves_out_frames_with_animals_not_exported(with_strays, tmp_path):
    result = export_kitti(with_strays, tmp_path / "out", store_path=tmp_path,
                          unlabelled="skip-frame")
    root = tmp_path / "out" / "training"
    assert (root / "mapping.csv").read_text() == ("index,video_id,frame,source_frame\n"
                                                  "000000,v1,1,1\n")
    assert [o["type"] for o in read_labels(root / "label_2" / "000000.txt")] == ["zebra"]
    assert sorted(p.name for p in (root / "image_2").iterdir()) == ["000000.png"]
    # The boxes of the frame left out are not counted, as written or as skipped.
    assert (result.n_boxes, result.n_ignored, result.n_skipped_frames) == (1, 0, 1)
    assert result.n_behind == 0


def test_a_bad_unlabelled_policy_writes_nothing(with_strays, tmp_path):
    with pytest.raises(InputError, match="--unlabelled 'sometimes'"):
        export_kitti(with_strays, tmp_path / "out", store_path=tmp_path,
                     unlabelled="sometimes")
    assert not (tmp_path / "out").exists()


def test_a_non_empty_out_dir_is_refused(hand_built, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("x")
    with pytest.raises(InputError):
        export_kitti(hand_built, out, store_path=tmp_path)
    assert sorted(p.name for p in out.iterdir()) == ["old.txt"]


# --- the survey store ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def survey_kitti(survey, tmp_path_factory):
    out = tmp_path_factory.mktemp("kitti") / "out"
    data = load_export(survey.store)
    return data, out, export_kitti(data, out, store_path=survey.store, velodyne=True)


def _samples(out: Path) -> list[tuple[str, str, int]]:
    rows = (out / "training" / "mapping.csv").read_text().splitlines()
    assert rows[0] == "index,video_id,frame,source_frame"
    return [(r.split(",")[0], r.split(",")[1], int(r.split(",")[2])) for r in rows[1:]]


@pytest.mark.slow
def test_datumaro_reads_every_line(survey_kitti):
    import datumaro as dm

    data, out, result = survey_kitti
    dataset = dm.Dataset.import_from(str(out / "training"), "kitti3d")
    labels = dataset.categories()[dm.AnnotationType.label]
    items = {item.id: item for item in dataset}
    samples = _samples(out)
    assert sorted(items) == [s[0] for s in samples]  # one item per frame
    n = 0
    for name, _, _ in samples:
        ours = read_labels(out / "training" / "label_2" / f"{name}.txt")
        anns = sorted(items[name].annotations, key=lambda a: a.id)
        assert len(anns) == len(ours)
        for ann, obj in zip(anns, ours, strict=True):
            n += 1
            assert labels[ann.label].name == obj["type"] == "zebra"
            attrs = ann.attributes
            assert isinstance(attrs["occluded"], int) and attrs["occluded"] == obj["occlusion"]
            assert attrs["truncated"] == pytest.approx(obj["truncation"])
            assert attrs["alpha"] == pytest.approx(obj["alpha"])
            assert attrs["rotation_y"] == pytest.approx(obj["ry"])
            np.testing.assert_allclose(attrs["dimensions"], [obj["h"], obj["w"], obj["l"]])
            np.testing.assert_allclose(attrs["location"], obj["loc"])
            np.testing.assert_allclose(ann.get_bbox(), [*obj["box2d"][:2],
                                                        *(obj["box2d"][2:] - obj["box2d"][:2])],
                                       atol=1e-4)  # Datumaro keeps float32
    assert n == result.n_boxes == data.n_boxes - result.n_behind - result.n_outside
    assert result.n_boxes > 0


@pytest.mark.slow
def test_labels_project_onto_the_frame_camera(survey_kitti):
    data, out, result = survey_kitti
    (video,) = data.videos
    checked = 0
    for name, _, frame in _samples(out):
        camera = video.cameras[frame]
        calib = read_calib(out / "training" / "calib" / f"{name}.txt")
        np.testing.assert_allclose(calib["P2"] @ _pad(calib["R0"]),
                                   np.c_[camera.K, np.zeros(3)], rtol=1e-5, atol=1e-3)
        np.testing.assert_array_equal(calib["P3"], calib["P2"])
        objects = read_labels(out / "training" / "label_2" / f"{name}.txt")
        rows = video.rows_at(frame)
        assert len(objects) == len(rows)  # none behind or outside in the survey
        for obj, row in zip(objects, rows, strict=True):
            box = video.boxes[int(row)]
            top = box.rotation[0][:, 2]
            assert math.degrees(math.acos(min(1.0, top @ camera.up_world))) < 0.01
            ours, depth = project(box.corners()[0], camera.cam2world, camera.K)
            assert (depth > 0).all()
            theirs = project_rect(calib, corners3d(obj))
            assert match_corners(ours, theirs) < 0.5
            velo = rect_to_velo(calib, corners3d(obj))
            assert match_corners(ours, project_velo(calib, velo)) < 0.5
            clipped = [max(ours[:, 0].min(), 0), max(ours[:, 1].min(), 0),
                       min(ours[:, 0].max(), video.width - 1),
                       min(ours[:, 1].max(), video.height - 1)]
            np.testing.assert_allclose(obj["box2d"], clipped, atol=0.006)
            assert obj["occlusion"] == (3 if np.isnan(video.occlusion_pct[row]) else
                                        0 if video.occlusion_pct[row] < 10 else
                                        1 if video.occlusion_pct[row] < 40 else 2)
            checked += 1
    assert checked == result.n_boxes and result.max_tilt_deg < 0.01


@pytest.mark.slow
def test_velodyne_points_project_into_the_image(survey_kitti):
    data, out, _ = survey_kitti
    (video,) = data.videos
    n_max = (video.layout.model[0] // 4 + 1) * (video.layout.model[1] // 4 + 1)
    samples = _samples(out)
    assert sorted(p.name for p in (out / "training" / "velodyne").iterdir()) == [
        f"{s[0]}.bin" for s in samples]
    for name, _, _ in samples:
        points = np.fromfile(out / "training" / "velodyne" / f"{name}.bin",
                             dtype=np.float32).reshape(-1, 4)
        assert 0 < len(points) <= n_max
        assert (points[:, 3] == 1.0).all() and np.isfinite(points).all()
        assert (points[:, 2] > 0).all()  # camera frame: in front
        uv = project_velo(read_calib(out / "training" / "calib" / f"{name}.txt"),
                          points[:, :3].astype(float))
        assert (uv >= -0.5 - 1e-3).all()
        assert (uv[:, 0] <= video.width - 0.5 + 1e-3).all()
        assert (uv[:, 1] <= video.height - 0.5 + 1e-3).all()


@pytest.mark.slow
def test_in_metres_every_length_scales_and_no_pixel_moves(survey, survey_kitti, tmp_path):
    from exporters.source import in_metres

    data, out, _ = survey_kitti
    metric, unit = in_metres(data, "metres")
    f = metric.videos[0].scale
    export_kitti(metric, tmp_path / "m", store_path=survey.store, velodyne=True)
    for name, _, _ in _samples(out):
        ours = [line.split() for line in (out / "training" / "label_2" / f"{name}.txt"
                                          ).read_text().splitlines()]
        theirs = [line.split() for line in (tmp_path / "m" / "training" / "label_2" /
                                            f"{name}.txt").read_text().splitlines()]
        for a, b in zip(ours, theirs, strict=True):
            assert a[:8] == b[:8]  # class, truncation, occlusion, alpha, 2D box
            if a[0] != "DontCare":
                assert np.allclose(np.array(b[8:14], float), np.array(a[8:14], float) * f,
                                   atol=2e-6 * f + 1e-6)  # dims, location
            assert a[14] == b[14]  # rotation_y
        points = [np.fromfile(d / "training" / "velodyne" / f"{name}.bin", np.float32
                              ).reshape(-1, 4) for d in (out, tmp_path / "m")]
        assert np.allclose(points[1][:, :3], points[0][:, :3] * f, rtol=1e-5, atol=1e-5)
        assert (tmp_path / "m" / "training" / "calib" / f"{name}.txt").read_text() == (
            out / "training" / "calib" / f"{name}.txt").read_text()


@pytest.mark.slow
def test_the_export_is_deterministic(survey, survey_kitti, tmp_path):
    data, out, _ = survey_kitti
    again = export_kitti(load_export(survey.store), tmp_path / "again", store_path=survey.store,
                         velodyne=True)
    first = {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    second = {p.relative_to(again.out_dir): p.read_bytes() for p in again.files}
    assert first == second


def _golden_tokens_match(ours: str, golden: str) -> bool:
    """Same lines and words; numbers equal to their printed precision (one unit in the last
    place for fixed decimals, 1e-9 relative for exponents), so a different machine's last
    bits do not fail the comparison."""
    a, b = ours.splitlines(), golden.splitlines()
    if len(a) != len(b):
        return False
    for la, lb in zip(a, b, strict=True):
        ta, tb = la.split(" "), lb.split(" ")
        if len(ta) != len(tb):
            return False
        for x, y in zip(ta, tb, strict=True):
            if x == y:
                continue
            try:
                fx, fy = float(x), float(y)
            except ValueError:
                return False
            decimals = len(y.split(".")[1]) if "." in y and "e" not in y else None
            tol = 1.01 * 10.0 ** -decimals if decimals is not None else 1e-9 * abs(fy) + 1e-12
            if abs(fx - fy) > tol:
                return False
    return True


@pytest.mark.slow
def test_golden_files(survey_kitti):
    _, out, _ = survey_kitti
    names = [s[0] for s in _samples(out)][:2]
    files = ["mapping.csv"] + [f"{d}/{n}.txt" for d in ("label_2", "calib") for n in names]
    if os.environ.get("WILDLIFT_UPDATE_GOLDEN") == "1":
        shutil.rmtree(GOLDEN, ignore_errors=True)
        for f in files:
            (GOLDEN / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(out / "training" / f, GOLDEN / f)
    if not (GOLDEN / "mapping.csv").exists():
        pytest.fail(f"no golden files in {GOLDEN}: run with WILDLIFT_UPDATE_GOLDEN=1")
    assert (out / "training" / "mapping.csv").read_text() == (GOLDEN / "mapping.csv").read_text()
    for f in files[1:]:
        ours, golden = (out / "training" / f).read_text(), (GOLDEN / f).read_text()
        assert _golden_tokens_match(ours, golden), f


def _datumaro_boxes(training: Path) -> dict[str, list[tuple[str, list[float]]]]:
    """Datumaro's reading of every label line: ``{item: [(label, [x1, y1, x2, y2])]}``."""
    import datumaro as dm

    dataset = dm.Dataset.import_from(str(training), "kitti3d")
    labels = dataset.categories()[dm.AnnotationType.label]
    out = {}
    for item in dataset:
        anns = sorted(item.annotations, key=lambda a: a.id)
        out[item.id] = [(labels[a.label].name, [a.get_bbox()[0], a.get_bbox()[1],
                                                a.get_bbox()[0] + a.get_bbox()[2],
                                                a.get_bbox()[1] + a.get_bbox()[3]])
                        for a in anns]
    return out


def _mask_edges(store: Path, frame: int, tracks: list[int] | None = None) -> list[list[float]]:
    """The mask boxes of a frame's detections (of the tracker tracks ``tracks``, else all)
    at their pixels' edges, by detection, from the store's own view."""
    with open_for_reading(store) as opened:
        rows = opened.query("SELECT track_id, x1, y1, x2, y2 FROM detections WHERE frame = ? "
                            "ORDER BY det_id", [frame]).to_pylist()
    return [[r[k] - 0.5 for k in ("x1", "y1", "x2", "y2")] for r in rows
            if tracks is None or r["track_id"] in tracks]


@pytest.mark.slow
def test_only_reviewed_marks_every_other_animal_dontcare(survey, tmp_path):
    data = load_export(survey.store, only_reviewed=True)
    result = export_kitti(data, tmp_path / "out", store_path=survey.store)
    read = _datumaro_boxes(tmp_path / "out" / "training")
    (video,) = data.videos
    samples = _samples(tmp_path / "out")
    assert [s[2] for s in samples] == [0, 2]
    with open_for_reading(survey.store) as opened:
        fitted_to = {(r["frame"], r["track_id"]): r["det_track_id"] for r in opened.query(
            "SELECT frame, track_id, det_track_id FROM boxes").to_pylist()}
    for name, _, frame in samples:
        (exported,) = video.track_ids[video.rows_at(frame)]
        others = sorted({t for (f, _), t in fitted_to.items() if f == frame}
                        - {fitted_to[frame, exported]})
        lines = read[name]
        assert [label for label, _ in lines] == ["zebra"] + ["DontCare"] * 6
        # Every other animal's mask box, in the order of the boxes' tracks.
        expected = [box for t in others for box in _mask_edges(survey.store, frame, [t])]
        np.testing.assert_allclose([b for _, b in lines[1:]], expected, atol=0.006)
    assert (result.n_boxes, result.n_ignored, result.n_skipped_frames) == (2, 12, 0)


@pytest.mark.slow
def test_skip_frame_keeps_only_frames_whose_every_animal_is_exported(survey, tmp_path):
    # Frame 1 holds the rejected box (no animal, by a person's word) and six others; frame
    # 3 holds seven, of which the predicate leaves one out.
    track, frame = survey.rejected
    assert frame == 1
    where = "b.frame IN (1, 3) AND NOT (b.frame = 3 AND b.track_id = 2)"
    data = load_export(survey.store, where=where)
    ignore = export_kitti(data, tmp_path / "ignore", store_path=survey.store)
    read = _datumaro_boxes(tmp_path / "ignore" / "training")
    assert [s[2] for s in _samples(tmp_path / "ignore")] == [1, 3]
    assert [label for label, _ in read["000000"]] == ["zebra"] * 6
    assert [label for label, _ in read["000001"]] == ["zebra"] * 6 + ["DontCare"]
    np.testing.assert_allclose(read["000001"][-1][1], _mask_edges(survey.store, 3, [2])[0],
                               atol=0.006)
    assert (ignore.n_boxes, ignore.n_ignored, ignore.n_skipped_frames) == (12, 1, 0)
    skip = export_kitti(data, tmp_path / "skip", store_path=survey.store,
                        unlabelled="skip-frame")
    assert [s[2] for s in _samples(tmp_path / "skip")] == [1]
    assert [label for label, _ in _datumaro_boxes(tmp_path / "skip" / "training")["000000"]
            ] == ["zebra"] * 6
    assert (skip.n_boxes, skip.n_ignored, skip.n_skipped_frames) == (6, 0, 1)


@pytest.mark.slow
def test_a_detection_without_a_box_is_dontcare_without_a_selection(strays, tmp_path):
    data = load_export(strays.store)
    result = export_kitti(data, tmp_path / "out", store_path=strays.store)
    read = _datumaro_boxes(tmp_path / "out" / "training")
    by_frame = {frame: name for name, _, frame in _samples(tmp_path / "out")}
    for frame, mask in (strays.untracked, strays.dropped):
        lines = read[by_frame[frame]]
        assert [label for label, _ in lines] == ["zebra"] * (len(lines) - 1) + ["DontCare"]
        np.testing.assert_allclose(lines[-1][1], [v - 0.5 for v in mask], atol=0.006)
    assert sum(label == "DontCare" for lines in read.values() for label, _ in lines) == 2
    assert result.n_ignored == 2 and result.n_boxes == data.n_boxes  # none counted as boxes
