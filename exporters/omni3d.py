"""Omni3D ("COCO-3D") export: one ``Omni3D_{name}_{split}.json`` and the frames it labels.

Layout under ``out_dir``::

    Omni3D_{name}_{split}.json
    images/{video_id}/{frame:06d}.jpg      one per (video, frame) with an exported box
                                           (with ``unlabelled="skip-frame"``: and no
                                           animal that is not exported)

The JSON is Omni3D's (``facebookresearch/omni3d`` DATA.md): ``info``, ``images``,
``categories``, ``annotations``, loadable by ``cubercnn.data.Omni3D`` and by plain
``pycocotools.coco.COCO`` (each annotation also carries COCO's ``bbox``, ``area`` and
``iscrowd``). ``file_path`` is relative to ``out_dir``. Output is deterministic: no dates,
keys sorted, floats rounded to 6 decimals, images and annotations numbered from 1 in
(video, frame, track) order, categories sorted by name and numbered from 1.

Units: lengths (``bbox3D_cam``, ``center_cam``, ``dimensions``) are in metres when the
export was scaled by the telemetry (``exporters.source.in_metres``; the CLI's ``--units``),
else in the reconstruction's units (each video's reconstruction has its own scale; Omni3D's
own datasets are metric). ``info["source"]`` says which, since Omni3D's ``info`` has no
units field.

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

Ignore regions
--------------
Omni3D's JSON has no ignore field of its own: cubercnn decides per annotation (its
``is_ignore``), and an annotation with ``valid3D`` false (or ``behind_camera`` true) is
ignored whatever its other values. It keeps such an annotation as a region of category -1:
proposals and anchors inside it are neither foreground nor background in training, and
its evaluation does not count a detection on it as false. COCO tools (pycocotools'
``COCOeval``, detectors built on it) know only ``iscrowd``: a crowd annotation is a region
to ignore. So every animal of an exported frame that is not exported
(`VideoExport.unlabelled`: the boxes ``--where`` / ``--only-reviewed`` left out, the
detections with no box) is written as an annotation with ``valid3D`` false and
``iscrowd`` 1 (no ``ignore`` key: mmdetection drops an annotation that carries one
instead of ignoring its region), after the frame's boxes and with the animal's category.
Its ``bbox`` (COCO's) is the region: the mask's box as ``bbox2D_tight``, else the box's
projection clipped to the image (cut at a near plane). A left-out box keeps its 3D values
(it is a box; ``valid3D`` false keeps it out of 3D training and makes it a region), a
detection has none (-1, ``behind_camera`` false). cubercnn's training loader, by default,
takes an annotation's 2D box from ``bbox2D_proj`` whatever its value, so where there is no
projection (no box, or a corner behind the camera) ``bbox2D_proj`` and ``bbox2D_trunc``
carry the region too, or the region would vanish. An animal whose region misses the image
gets none. With ``unlabelled="skip-frame"`` such frames are left out instead. The
result's ``n_boxes`` counts the exported boxes only, ``n_ignored`` the ignore annotations,
``n_skipped_frames`` the frames left out.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from exporters.source import (
    ExportResult,
    ExportSet,
    FrameCamera,
    VideoExport,
    image_extent,
    inside,
    prepare_out_dir,
    unlabelled_policy,
)
from wildlift.errors import ExportError, InputError
from wildlift.geometry import OrientedBoxes, invert_pose, transform_points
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
SOURCE = "WildLIFT (drone wildlife video lifted to 3D boxes); lengths in {units}"
URL = ""
JPEG_QUALITY = 95
DIGITS = 6

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
_NONE4 = [-1, -1, -1, -1]


def export_omni3d(data: ExportSet, out_dir: Path, *, split: str = "train",
                  name: str = "WildLIFT", unlabelled: str = "ignore",
                  units: str = "reconstruction units") -> ExportResult:
    """Write ``data`` as Omni3D under ``out_dir`` (created; a non-empty folder is refused):
    ``Omni3D_{name}_{split}.json`` and ``images/{video_id}/{frame:06d}.jpg`` for every frame
    with a box. Lengths are as ``data`` has them, named by ``units`` in ``info["source"]``
    (``exporters.source.in_metres``). The animals of an exported frame that
    are not exported become ignore annotations (``unlabelled="ignore"``), or the frame is
    left out (``"skip-frame"``)."""
    for label, value in (("split", split), ("name", name)):
        if not _NAME.fullmatch(value):
            raise InputError(f"Omni3D {label} {value!r}: use letters, digits, '.', '_', '-'")
    policy = unlabelled_policy(unlabelled)
    out_dir = prepare_out_dir(out_dir)
    # Which frames are written, with their boxes (frame, track order) and ignore regions.
    planned: list[tuple[VideoExport, int, list[int], list[dict[str, Any]]]] = []
    n_skipped = 0
    for video in sorted(data.videos, key=lambda v: v.video_id):
        by_frame: dict[int, list[int]] = {}
        for i in np.lexsort((video.track_ids, video.frames)):
            by_frame.setdefault(int(video.frames[i]), []).append(int(i))
        for frame, rows in by_frame.items():
            ignores = [a for j in video.unlabelled.rows_at(frame)
                       if (a := _ignore_annotation(video, int(j))) is not None]
            if ignores and policy == "skip-frame":
                n_skipped += 1
                continue
            planned.append((video, frame, rows, ignores))
    names = sorted({video.classes[i] for video, _, rows, _ in planned for i in rows}
                   | {a["category_name"] for *_, ignores in planned for a in ignores})
    category_ids = {c: i for i, c in enumerate(names, start=1)}
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    written: dict[str, tuple[VideoExport, list[int]]] = {}
    n_boxes = 0
    for video, frame, rows, ignores in planned:
        image_id = len(images) + 1
        images.append(_image(video, frame, image_id))
        for i in rows:
            annotations.append(_annotation(video, i, len(annotations) + 1, image_id,
                                           category_ids))
        n_boxes += len(rows)
        for a in ignores:
            annotations.append({**a, "id": len(annotations) + 1, "image_id": image_id,
                                "category_id": category_ids[a["category_name"]]})
        written.setdefault(video.video_id, (video, []))[1].append(frame)
    for video, frames in written.values():
        _write_images(video, frames, out_dir)
    unit_text = "metres" if units == "metres" else "reconstruction units, not metres"
    dataset = {
        "info": {"id": DATASET_ID, "source": SOURCE.format(units=unit_text), "name": name,
                 "split": split, "version": VERSION, "url": URL},
        "images": images,
        "categories": [{"id": category_ids[c], "name": c, "supercategory": "animal"}
                       for c in names],
        "annotations": annotations,
    }
    path = out_dir / f"Omni3D_{name}_{split}.json"
    path.write_text(dumps(dataset) + "\n", encoding="utf-8")
    return ExportResult.of(out_dir, n_boxes, len(written), len(annotations) - n_boxes,
                           n_skipped)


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


def _geometry(box: OrientedBoxes, camera: FrameCamera, width: int, height: int
              ) -> dict[str, Any]:
    """The 3D fields of one box (a length-1 `OrientedBoxes`) in ``camera``, and its
    projected boxes and truncation (-1 when a corner is at or behind the camera)."""
    center_cam, R_cam, corners = box_in_camera(box.center[0], box.dims[0], box.rotation[0],
                                               camera.cam2world)
    length, box_width, box_height = (float(d) for d in box.dims[0])
    behind = bool((corners[:, 2] <= 0).any())
    proj, trunc, truncation = _NONE4, _NONE4, -1.0
    if not behind:
        uv = corners @ camera.K.T
        uv = uv[:, :2] / uv[:, 2:]
        proj_box = np.concatenate([uv.min(0), uv.max(0)])
        proj = proj_box.tolist()
        clipped = _clip(proj_box, width, height)
        proj_area = _area(proj_box)
        if proj_area > 0:
            inside = _area(clipped)
            truncation = 1.0 - inside / proj_area
            if inside > 0:
                trunc = clipped.tolist()
    return {"bbox2D_proj": proj, "bbox2D_trunc": trunc, "bbox3D_cam": corners.tolist(),
            "center_cam": center_cam.tolist(), "dimensions": [box_width, box_height, length],
            "R_cam": R_cam.tolist(), "behind_camera": behind, "truncation": truncation}


_NO_GEOMETRY: dict[str, Any] = {
    "bbox2D_proj": _NONE4, "bbox2D_trunc": _NONE4, "bbox3D_cam": [[-1, -1, -1]] * 8,
    "center_cam": [-1, -1, -1], "dimensions": [-1, -1, -1], "R_cam": [[-1, -1, -1]] * 3,
    "behind_camera": False, "truncation": -1}
"""An ignore region without a box: every 3D value unknown."""


def _clip(box: np.ndarray, width: int, height: int) -> np.ndarray:
    """``box`` (x1, y1, x2, y2) clipped to the image, [-0.5, W - 0.5] x [-0.5, H - 0.5]."""
    image = np.array([-0.5, -0.5, width - 0.5, height - 0.5])
    return np.concatenate([np.maximum(box[:2], image[:2]), np.minimum(box[2:], image[2:])])


def _tight(bbox2d: np.ndarray) -> list[float]:
    """A mask's box (pixel index range, ends exclusive) in K's pixel coordinates, -1s
    without a mask."""
    return (np.asarray(bbox2d) - 0.5).tolist() if np.isfinite(bbox2d).all() else _NONE4


def _visibility(occlusion_pct: float) -> float:
    if not np.isfinite(occlusion_pct):
        return -1.0
    return float(np.clip(1.0 - occlusion_pct / 100.0, 0.0, 1.0))


def _annotation(video: VideoExport, i: int, ann_id: int, image_id: int,
                category_ids: dict[str, int]) -> dict[str, Any]:
    camera = video.cameras[int(video.frames[i])]
    geometry = _geometry(video.boxes[i], camera, video.width, video.height)
    tight = _tight(video.bbox2d[i])
    x1, y1, x2, y2 = tight if tight[0] != -1 else geometry["bbox2D_trunc"]
    bbox, area = (([x1, y1, x2 - x1, y2 - y1], (x2 - x1) * (y2 - y1)) if x1 != -1
                  else (_NONE4, -1.0))
    category = video.classes[i]
    return {
        "id": ann_id, "image_id": image_id, "category_id": category_ids[category],
        "category_name": category, "valid3D": True, "bbox2D_tight": tight, **geometry,
        "visibility": _visibility(float(video.occlusion_pct[i])),
        "segmentation_pts": -1, "lidar_pts": -1, "depth_error": -1,
        "bbox": bbox, "area": area, "iscrowd": 0,
    }


def _ignore_annotation(video: VideoExport, j: int) -> dict[str, Any] | None:
    """Row ``j`` of ``video.unlabelled`` as an ignore annotation, without its ids; None when
    its region misses the image."""
    unlabelled = video.unlabelled
    camera = video.cameras[int(unlabelled.frames[j])]
    box = unlabelled.box(j)
    geometry = (dict(_NO_GEOMETRY) if box is None
                else _geometry(box, camera, video.width, video.height))
    tight = _tight(unlabelled.bbox2d[j])
    region: list[float] | None = None
    if tight[0] != -1:
        region = tight
    elif geometry["bbox2D_trunc"][0] != -1:
        region = geometry["bbox2D_trunc"]
    elif box is not None:
        extent = image_extent(transform_points(invert_pose(camera.cam2world),
                                               box.corners()[0]), camera.K)
        if extent is not None:
            clipped = _clip(np.array(extent), video.width, video.height)
            region = clipped.tolist() if _area(clipped) > 0 else None
    if region is None:
        return None
    for key in ("bbox2D_proj", "bbox2D_trunc"):
        if geometry[key][0] == -1:
            geometry[key] = region
    x1, y1, x2, y2 = region
    return {
        "category_name": unlabelled.classes[j], "valid3D": False, "bbox2D_tight": tight,
        **geometry, "visibility": _visibility(float(unlabelled.occlusion_pct[j])),
        "segmentation_pts": -1, "lidar_pts": -1, "depth_error": -1,
        "bbox": [x1, y1, x2 - x1, y2 - y1], "area": (x2 - x1) * (y2 - y1), "iscrowd": 1,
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
