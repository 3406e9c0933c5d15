"""Omni3D ("COCO-3D") export: one ``Omni3D_{name}_{split}.json`` and the frames it labels.

Layout under ``out_dir``::

    Omni3D_{name}_{split}.json
    images/{video_id}/{frame:06d}.jpg      one per (video, frame) with an exported box

The JSON is Omni3D's (``facebookresearch/omni3d`` DATA.md): ``info``, ``images``,
``categories``, ``annotations``, loadable by ``cubercnn.data.Omni3D`` and by plain
``pycocotools.coco.COCO`` (each annotation also carries COCO's ``bbox``, ``area`` and
``iscrowd``). ``file_path`` is relative to ``out_dir``. Output is deterministic: no dates,
keys sorted, floats rounded to 6 decimals, images and annotations numbered from 1 in
(video, frame, track) order, categories sorted by name and numbered from 1.

Units: lengths (``bbox3D_cam``, ``center_cam``, ``dimensions``) are in the reconstruction's
units, not metres (Omni3D's own datasets are metric); each video's reconstruction has its
own scale. ``info["source"]`` says so too, since Omni3D's ``info`` has no units field.

Conventions
-----------
Camera frame: OpenCV, as Omni3D's (+x right, +y down, +z forward). ``center_cam`` and
``R_cam`` come from the frame's ``cam2world``: ``R_cam_wl = R_c2w^T R_box`` and
``center_cam = R_c2w^T (c - t_c2w)``.

Object axes. WildLIFT's semantic box (``exporters.source``) has local x = front (length),
y = left (width), z = top (height, up). Omni3D's object frame (cubercnn
``get_cuboid_verts_faces``: ``verts = R_cam @ local + center_cam``, ``dimensions =
[w, h, l]``) has local x = length, y = height, z = width, and an upright object at
``R_cam = I`` has its y along camera +y, i.e. *down*. So ``R_cam = R_cam_wl @ P`` with

    P = [[1, 0, 0],
         [0, 0, 1],
         [0, -1, 0]]

whose column j is Omni3D axis j written in WildLIFT's box axes. Derivation: a direction u
in Omni3D object coordinates is w = P u in WildLIFT's, and both must reach the same camera
direction, ``R_cam_omni u = R_cam_wl P u``. Column 0: Omni3D x is the length axis, WildLIFT
+x (the heading). Column 1: Omni3D y is the height axis pointing down, WildLIFT -z.
Column 2: Omni3D z is the width axis, WildLIFT +y or -y; only +y makes
``det P = +1`` (``det [e_x, -e_z, s e_y] = s``), so ``R_cam`` stays a proper rotation and
Omni3D +z is the animal's LEFT. The full rotation is kept (no yaw-only reduction: a drone's
oblique camera needs all three angles, which Omni3D, unlike KITTI, can hold).

Corner order (``bbox3D_cam``, 8 x 3), exactly cubercnn's ``get_cuboid_verts_faces``, in
Omni3D object coordinates (x, y, z) = (±l/2, ±h/2, ±w/2)::

    v0 (-,-,-)  v1 (+,-,-)  v2 (+,+,-)  v3 (-,+,-)      z = -w/2: Omni3D's "front" face
    v4 (-,-,+)  v5 (+,-,+)  v6 (+,+,+)  v7 (-,+,+)      z = +w/2: Omni3D's "back" face

so |v0v1| = l, |v0v3| = h, |v0v4| = w and each face runs TL, TR, BR, BL (x grows to the
right, y downwards). Omni3D's "front" is the object's local -z face (at ``R_cam = I`` the
face nearer the camera), not the heading: cubercnn builds that face from z = -w/2 and the
published data agree (|v0v4| = w, so front and back differ along the width). Through P,
local -z is WildLIFT -y, so v0-v3 is the animal's RIGHT flank and v4-v7 its LEFT; the
heading (WildLIFT front) is the direction v0 -> v1, the top face is v0 v1 v5 v4. In
WildLIFT's face terms: v0 back-top-right, v1 front-top-right, v2 front-bottom-right,
v3 back-bottom-right, v4-v7 the same on the left.

2D boxes (``[x1, y1, x2, y2]``) are all in K's pixel coordinates (integer coordinates are
pixel centres, the image spans [-0.5, W - 0.5] x [-0.5, H - 0.5]), so a tight box and the
projection of the same box agree: ``bbox2D_tight`` is the tracked detection's mask box
(edges between pixels, so ends shifted by -0.5 from its index range), ``bbox2D_proj`` the
box of the 8 projected corners, ``bbox2D_trunc`` that box clipped to the image;
``truncation`` is the share of ``bbox2D_proj``'s area outside the image. COCO's ``bbox`` is
``[x, y, w, h]`` of the tight box, else of the truncated one, ``area`` its w * h.

Unknown values are -1, never 0 (cubercnn ignores ``lidar_pts == 0`` and
``segmentation_pts == 0``): ``bbox2D_tight`` without a mask, ``visibility`` without a
viewpoint run (else 1 - occlusion_pct / 100), the projected boxes and ``truncation`` when a
corner is at or behind the camera (``behind_camera`` true), ``bbox2D_trunc`` when the
projection misses the image (then ``truncation`` is 1), ``segmentation_pts``,
``lidar_pts`` and ``depth_error`` always. ``valid3D`` is true: every exported box is a 3D
box a fit or a person set.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from exporters.source import ExportResult, ExportSet, VideoExport, inside, prepare_out_dir
from wildlift.errors import ExportError, InputError
from wildlift.rt.video import SampledFrame, read_frames

P = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""WildLIFT box axes -> Omni3D object axes: ``R_cam_omni = R_cam_wl @ P`` (column j is Omni3D
axis j in WildLIFT box coordinates; a proper rotation)."""

CORNER_SIGNS = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                         [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
"""(8, 3) signs of cubercnn's corners v0..v7 on Omni3D's local (x, y, z) = (l, h, w) axes."""

DATASET_ID = 1000
"""``info["id"]`` and every image's ``dataset_id``: a fixed value, so exports compare byte
for byte (Omni3D's ``info`` types ``id`` as a string; its loaders never read it)."""

VERSION = "1"
SOURCE = ("WildLIFT (drone wildlife video lifted to 3D boxes); lengths in reconstruction "
          "units, not metres")
URL = ""
JPEG_QUALITY = 95
DIGITS = 6

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
_NONE4 = [-1, -1, -1, -1]


def export_omni3d(data: ExportSet, out_dir: Path, *, split: str = "train",
                  name: str = "WildLIFT") -> ExportResult:
    """Write ``data`` as Omni3D under ``out_dir`` (created; a non-empty folder is refused):
    ``Omni3D_{name}_{split}.json`` and ``images/{video_id}/{frame:06d}.jpg`` for every frame
    with a box. Lengths stay in reconstruction units."""
    for label, value in (("split", split), ("name", name)):
        if not _NAME.fullmatch(value):
            raise InputError(f"Omni3D {label} {value!r}: use letters, digits, '.', '_', '-'")
    out_dir = prepare_out_dir(out_dir)
    videos = sorted(data.videos, key=lambda v: v.video_id)
    names = sorted({c for v in videos for c in v.classes})
    category_ids = {c: i for i, c in enumerate(names, start=1)}
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    n_videos = 0
    for video in videos:
        order = np.lexsort((video.track_ids, video.frames))
        frames = sorted({int(video.frames[i]) for i in order})
        if not frames:
            continue
        n_videos += 1
        image_ids = {}
        for frame in frames:
            image_ids[frame] = len(images) + 1
            images.append(_image(video, frame, image_ids[frame]))
        for i in order:
            frame = int(video.frames[i])
            annotations.append(_annotation(video, int(i), len(annotations) + 1,
                                           image_ids[frame], category_ids))
        _write_images(video, frames, out_dir)
    dataset = {
        "info": {"id": DATASET_ID, "source": SOURCE, "name": name, "split": split,
                 "version": VERSION, "url": URL},
        "images": images,
        "categories": [{"id": category_ids[c], "name": c, "supercategory": "animal"}
                       for c in names],
        "annotations": annotations,
    }
    path = out_dir / f"Omni3D_{name}_{split}.json"
    path.write_text(dumps(dataset) + "\n", encoding="utf-8")
    return ExportResult.of(out_dir, len(annotations), n_videos)


def dumps(dataset: dict[str, Any]) -> str:
    """The canonical text of an Omni3D dict: keys sorted, floats rounded to 6 decimals,
    compact separators, ASCII."""
    return json.dumps(_rounded(dataset), sort_keys=True, separators=(",", ":"),
                      allow_nan=False)


def _rounded(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_rounded(v) for v in value]
    if isinstance(value, bool | int | str) or value is None:
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    number = float(value)
    if not np.isfinite(number):
        raise ExportError(f"Omni3D export: a non-finite number {number} reached the JSON")
    return round(number, DIGITS) + 0.0  # + 0.0 turns -0.0 into 0.0


def image_path(video_id: str, frame: int) -> str:
    """An image's ``file_path``, relative to the export folder."""
    return f"images/{video_id}/{frame:06d}.jpg"


def _image(video: VideoExport, frame: int, image_id: int) -> dict[str, Any]:
    return {"id": image_id, "dataset_id": DATASET_ID, "width": int(video.width),
            "height": int(video.height), "file_path": image_path(video.video_id, frame),
            "K": video.cameras[frame].K.tolist(), "src_90_rotate": 0, "src_flagged": False}


def box_in_camera(center_world: np.ndarray, dims_lwh: np.ndarray, R_world: np.ndarray,
                  cam2world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One WildLIFT box (centre (3,), dims (l, w, h), local-to-world R (3, 3)) as Omni3D's
    ``center_cam (3,)``, ``R_cam (3, 3)`` (object to camera, proper) and ``bbox3D_cam (8, 3)``
    in the camera of ``cam2world (4, 4)``."""
    R_c2w, t_c2w = cam2world[:3, :3], cam2world[:3, 3]
    center_cam = R_c2w.T @ (np.asarray(center_world, float) - t_c2w)
    R_cam = _nearest_rotation(R_c2w.T @ R_world @ P)
    length, width, height = dims_lwh
    local = CORNER_SIGNS * (0.5 * np.array([length, height, width]))
    return center_cam, R_cam, local @ R_cam.T + center_cam


def _nearest_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation nearest R (SVD), so rounding in cam2world never gives det != +1."""
    u, _, vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _annotation(video: VideoExport, i: int, ann_id: int, image_id: int,
                category_ids: dict[str, int]) -> dict[str, Any]:
    frame = int(video.frames[i])
    camera = video.cameras[frame]
    box = video.boxes[i]
    center_cam, R_cam, corners = box_in_camera(box.center[0], box.dims[0], box.rotation[0],
                                               camera.cam2world)
    length, width, height = (float(d) for d in box.dims[0])
    behind = bool((corners[:, 2] <= 0).any())
    proj, trunc, truncation = _NONE4, _NONE4, -1.0
    if not behind:
        uv = corners @ camera.K.T
        uv = uv[:, :2] / uv[:, 2:]
        proj_box = np.concatenate([uv.min(0), uv.max(0)])
        proj = proj_box.tolist()
        image = np.array([-0.5, -0.5, video.width - 0.5, video.height - 0.5])
        clipped = np.concatenate([np.maximum(proj_box[:2], image[:2]),
                                  np.minimum(proj_box[2:], image[2:])])
        proj_area = _area(proj_box)
        if proj_area > 0:
            inside = _area(clipped)
            truncation = 1.0 - inside / proj_area
            if inside > 0:
                trunc = clipped.tolist()
    tight = (video.bbox2d[i] - 0.5).tolist() if np.isfinite(video.bbox2d[i]).all() else _NONE4
    x1, y1, x2, y2 = tight if tight[0] != -1 else trunc
    bbox, area = (([x1, y1, x2 - x1, y2 - y1], (x2 - x1) * (y2 - y1)) if x1 != -1
                  else (_NONE4, -1.0))
    occlusion = float(video.occlusion_pct[i])
    visibility = (-1.0 if not np.isfinite(occlusion)
                  else float(np.clip(1.0 - occlusion / 100.0, 0.0, 1.0)))
    category = video.classes[i]
    return {
        "id": ann_id, "image_id": image_id, "category_id": category_ids[category],
        "category_name": category, "valid3D": True,
        "bbox2D_tight": tight, "bbox2D_proj": proj, "bbox2D_trunc": trunc,
        "bbox3D_cam": corners.tolist(), "center_cam": center_cam.tolist(),
        "dimensions": [width, height, length], "R_cam": R_cam.tolist(),
        "behind_camera": behind, "visibility": visibility, "truncation": truncation,
        "segmentation_pts": -1, "lidar_pts": -1, "depth_error": -1,
        "bbox": bbox, "area": area, "iscrowd": 0,
    }


def _area(box: np.ndarray) -> float:
    return float(max(box[2] - box[0], 0.0) * max(box[3] - box[1], 0.0))


def _write_images(video: VideoExport, frames: list[int], out_dir: Path) -> None:
    folder = inside(out_dir, f"images/{video.video_id}")
    folder.mkdir(parents=True, exist_ok=True)
    wanted = [SampledFrame(video.cameras[f].frame, video.cameras[f].source_frame,
                           video.cameras[f].t) for f in frames]
    written = set()
    for decoded in read_frames(video.path, wanted):
        rgb = decoded.rgb
        if rgb.shape[:2] != (video.height, video.width):
            raise ExportError(f"{video.path}: frame {decoded.source_frame} is "
                              f"{rgb.shape[1]}x{rgb.shape[0]}, the store says "
                              f"{video.width}x{video.height}")
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                                [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise ExportError(f"{video.video_id} frame {decoded.frame}: JPEG encoding failed")
        inside(out_dir, image_path(video.video_id, decoded.frame)).write_bytes(jpeg.tobytes())
        written.add(decoded.frame)
    missing = sorted(set(frames) - written)
    if missing:
        raise ExportError(f"{video.path}: frames {missing} were not decoded")
