"""KITTI 3D object export: ``training/{image_2,label_2,calib}`` (and ``velodyne``).

One sample per (video, frame) that has at least one written box (and, with
``unlabelled="skip-frame"``, no animal that is not written), videos in the order of the
`ExportSet`, frames in order; six-digit names from ``000000``. ``training/mapping.csv``
(``index,video_id,frame,source_frame``) says which frame each sample is. Images are the
video's frames as PNG. Each frame uses its own camera (``cam2world``, ``K`` at the video's
resolution).

Conventions
-----------
- **Rectification.** KITTI boxes only turn about the camera's y axis, and a drone camera is
  pitched (and rolled). The ``R0_rect`` slot carries a gravity-aligned virtual camera with
  the frame camera's origin: its y axis is "down" (``-up``) in camera coordinates, its z
  axis the camera's forward projected on the horizontal plane (for a camera looking
  straight down, the image's "up" direction projected instead), and x = y x z (x right,
  right-handed). ``R0_rect`` maps camera coordinates to rectified ones. KITTI projects
  ``x = P2 · R0_rect · X_cam``, so ``P2 = K [R0_rect^T | 0]`` projects *rectified*
  coordinates and ``P2 · R0_rect = K [I | 0]``: the image is the frame's own.
- **Up.** With gimbal telemetry, ``up`` is the frame's `FrameCamera.up_world`. Without it,
  the mean of the top (local z) axes of the frame's boxes, normalised; with no usable mean,
  ``R0_rect`` is the identity (the camera itself). A box whose top is not ``up`` loses its
  tilt (see below).
- **Calib.** All seven lines, ``KEY: v v ...`` single-space separated, row-major, ``%.12e``.
  ``P0``, ``P1`` and ``P3`` equal ``P2`` (one camera; no stereo baseline).
  ``Tr_velo_to_cam`` and ``Tr_imu_to_velo`` are ``[I | 0]``: the "velodyne" points are
  written in the (unrectified) camera frame, and there is no IMU.
- **Labels**, 15 single-space separated fields per box, boxes in track order:
  ``type`` the class (species; whitespace becomes ``_``); ``truncated`` the share of the
  area of the box's projected 2D extent (its 8 corners, clipped against a near plane when
  the box crosses the camera plane) outside the image, 2 decimals; ``occluded`` an integer
  from ``occlusion_pct`` (WildLIFT-V's share of the visible faces hidden by other
  animals): 0 below 10 %, 1 below 40 %, 2 otherwise, 3 unknown (NaN); ``alpha`` =
  ``rotation_y - atan2(x, z)`` wrapped to [-pi, pi]; ``bbox`` the projected corners' 2D
  box clipped to [0, W-1] x [0, H-1], pixels, 2 decimals; ``dimensions`` ``h w l`` (the
  box's local z, y, x extents); ``location`` the box centre lowered by h/2 along gravity
  in rectified coordinates (the bottom centre for an upright box, and KITTI's centre
  ``loc - (0, h/2, 0)`` is exactly ours); ``rotation_y`` from the heading d (the box's x
  axis in rectified coordinates): ``-atan2(d_z, d_x)``, so ry = 0 faces camera +x and
  ry = -pi/2 faces away along +z. Angles, dimensions and locations carry 6 decimals
  (reconstruction scale is arbitrary, so 2 would be too coarse); an angle of +-pi is
  written 3.141592, inside [-pi, pi].
- **Skipped boxes**: centre behind the camera (camera or rectified z <= 0; in a view near
  nadir that includes boxes in view but behind the rectified camera's vertical plane) and
  boxes whose 2D box is empty (wholly outside the image); `KittiResult` counts them. A
  frame left with no box gets no sample, so no label file is empty (Datumaro's format
  detection refuses empty ones).
- **DontCare**: in a written frame, every animal that is not written gets KITTI's
  ``DontCare -1 -1 -10 x1 y1 x2 y2 -1 -1 -1 -1000 -1000 -1000 -10`` line, after the
  objects (the KITTI readers of OpenPCDet and mmdetection3d count the other lines and take
  that many from the top as the objects), so that a detector is not taught that it is
  background and the evaluation does not count a detection on it as false: the boxes
  ``--where`` / ``--only-reviewed`` left out, the detections with no box
  (`VideoExport.unlabelled`), and written-frame boxes KITTI cannot hold (skipped above)
  that are still in the picture. The region is the mask's box (its pixel edges,
  ``x1 - 0.5 .. x2 - 0.5``, as the projected boxes are in K's pixel coordinates), else the
  box's projected extent (cut at a near plane), clipped like ``bbox``; an animal whose
  region misses the image gets none. With ``unlabelled="skip-frame"`` such frames get no
  sample instead. `KittiResult` counts the lines (``n_ignored``) and the frames left out
  (``n_skipped_frames``); DontCare lines are never counted as boxes.
- **Units** are metres when the export was scaled by the telemetry
  (``exporters.source.in_metres``; the CLI's ``--units``, by default metres where every
  video has a scale), else reconstruction units, not the metres KITTI assumes.
- ``velodyne=True``: ``velodyne/NNNNNN.bin``, float32 ``x y z intensity`` rows, the frame's
  reconstruction pointmap (from its depth artifact) at every 4th model pixel in each
  direction, finite and with confidence >= 1, in the camera frame; intensity 1.0.

What KITTI cannot hold
----------------------
Box roll and pitch relative to gravity (`KittiResult.max_tilt_deg` reports the largest
dropped tilt; fitted boxes with telemetry have none), track ids (see ``mapping.csv`` for
frames; tracks are not kept), the face labels beyond the heading, and scale.

Using the export with KITTI tools
---------------------------------
KITTI's evaluation scripts (the devkit, OpenPCDet's ``kitti_object_eval_python``,
mmdetection3d) hard-code their class lists (Car, Pedestrian, Cyclist, Van,
Person_sitting, Truck, ...): animal classes need a remap to one of them or a patched
``CLASS_NAMES``. Their difficulty filter also ignores ground truth whose 2D box is at most
25 px tall (``MIN_HEIGHT = [40, 25, 25]``), which removes most small drone-view animals.
Parsers that read by line index (OpenPCDet: lines[2] = P2, lines[4] = R0_rect) and split on
single spaces read these files as written.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from exporters.source import (
    ExportResult,
    ExportSet,
    FrameCamera,
    VideoExport,
    image_extent,
    prepare_out_dir,
    unlabelled_policy,
)
from store import ArtifactRef, ArtifactStore
from wildlift.errors import ExportError
from wildlift.geometry import OrientedBoxes, invert_pose, transform_points
from wildlift.io.cut3r import Cut3rLayout
from wildlift.rt.types import Reconstruction
from wildlift.rt.video import SampledFrame, read_frames

CALIB_KEYS = ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo")
VELODYNE_STRIDE = 4
"""Every how many model pixels, in each direction, a velodyne point is kept."""

DONTCARE = "DontCare"


@dataclass(frozen=True)
class KittiResult(ExportResult):
    """`ExportResult` plus what the KITTI export left out."""

    n_behind: int = 0
    """Boxes skipped because their centre is behind the (rectified) camera."""
    n_outside: int = 0
    """Boxes skipped because their projection misses the image."""
    max_tilt_deg: float = 0.0
    """The largest angle between a written box's top axis and gravity's up: roll and pitch
    that KITTI's yaw-only boxes drop."""


@dataclass(frozen=True)
class KittiObject:
    """One label line's values."""

    type: str
    truncated: float
    occluded: int
    alpha: float
    bbox: tuple[float, float, float, float]
    dimensions: tuple[float, float, float]
    """h, w, l."""
    location: tuple[float, float, float]
    """Bottom centre, rectified camera coordinates."""
    rotation_y: float

    def line(self) -> str:
        fields = [self.type, _fixed(self.truncated, 2), str(self.occluded),
                  _angle(self.alpha), *(_fixed(v, 2) for v in self.bbox),
                  *(_fixed(v, 6) for v in self.dimensions),
                  *(_fixed(v, 6) for v in self.location), _angle(self.rotation_y)]
        return " ".join(fields)


def _fixed(value: float, decimals: int) -> str:
    """``value`` with ``decimals`` decimals, never "-0.00"."""
    return f"{round(float(value), decimals) + 0.0:.{decimals}f}"


def _angle(a: float) -> str:
    """An angle in [-pi, pi] with 6 decimals: +-pi round out of the range (3.141593), so both
    are written as 3.141592."""
    text = _fixed(a, 6)
    return "3.141592" if text in ("3.141593", "-3.141593") else text


def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else None


def rectification(up_cam: np.ndarray | None) -> np.ndarray:
    """``R0_rect (3, 3)``, camera to the gravity-aligned rectified frame, for ``up_cam (3,)``
    (world up in camera coordinates); the identity for None or a zero vector. Entries
    below 1e-12 in magnitude are set to 0.

    Rows are the rectified axes in camera coordinates: y = -up, z = the camera's forward
    (+z) on the horizontal plane (its image-up, -y, when it looks straight up or down),
    x = y x z.
    """
    up = None if up_cam is None else _unit(np.asarray(up_cam, dtype=float))
    if up is None:
        return np.eye(3)
    y = -up
    z = None
    for forward in (np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0])):
        z = _unit(forward - forward.dot(up) * up)
        if z is not None:
            break
    assert z is not None  # forward and image-up are orthogonal: one is off the vertical
    R0 = np.stack([np.cross(y, z), y, z])
    # Round-off residue (1e-17) would make the calib text depend on the machine's last bits.
    R0[np.abs(R0) < 1e-12] = 0.0
    return R0


def frame_up_cam(camera: FrameCamera, boxes: OrientedBoxes) -> np.ndarray | None:
    """World up in ``camera``'s coordinates: from telemetry, else the mean top axis of
    ``boxes`` (the frame's boxes), else None."""
    if camera.up_world is not None:
        up_world = np.asarray(camera.up_world, dtype=float)
    elif len(boxes):
        up_world = boxes.rotation[:, :, 2].mean(axis=0)
    else:
        return None
    up_world = _unit(up_world)
    if up_world is None:
        return None
    return invert_pose(camera.cam2world)[:3, :3] @ up_world


def projection_matrix(K: np.ndarray, R0_rect: np.ndarray) -> np.ndarray:
    """``P2 (3, 4) = K [R0_rect^T | 0]``: projects rectified coordinates, so that
    ``P2 · R0_rect · X_cam = K · X_cam``."""
    P = np.zeros((3, 4))
    P[:, :3] = np.asarray(K, dtype=float) @ np.asarray(R0_rect, dtype=float).T
    return P


def calib_text(K: np.ndarray, R0_rect: np.ndarray) -> str:
    """The seven calib lines."""
    P2 = projection_matrix(K, R0_rect)
    identity = np.eye(3, 4)
    values = {"P0": P2, "P1": P2, "P2": P2, "P3": P2, "R0_rect": np.asarray(R0_rect, float),
              "Tr_velo_to_cam": identity, "Tr_imu_to_velo": identity}
    return "".join(f"{key}: " + " ".join(f"{v + 0.0:.12e}" for v in values[key].ravel()) + "\n"
                   for key in CALIB_KEYS)


def occluded_level(occlusion_pct: float) -> int:
    """KITTI's occlusion integer from a percentage: 0 < 10, 1 < 40, 2 otherwise, 3 NaN."""
    if not np.isfinite(occlusion_pct):
        return 3
    return 0 if occlusion_pct < 10 else 1 if occlusion_pct < 40 else 2


def wrap_angle(a: float) -> float:
    """``a`` in [-pi, pi]."""
    return float(math.atan2(math.sin(a), math.cos(a)))


def class_token(name: str) -> str:
    """A class name as one whitespace-free KITTI token."""
    return "_".join(str(name).split()) or "animal"


def _clipped(extent: tuple[float, float, float, float], width: int, height: int
             ) -> tuple[float, float, float, float] | None:
    """``extent`` clipped to [0, W-1] x [0, H-1]; None when nothing of it is left."""
    x1, y1, x2, y2 = extent
    cx1, cy1 = min(max(x1, 0.0), width - 1.0), min(max(y1, 0.0), height - 1.0)
    cx2, cy2 = min(max(x2, 0.0), width - 1.0), min(max(y2, 0.0), height - 1.0)
    if cx2 <= cx1 or cy2 <= cy1:
        return None
    return cx1, cy1, cx2, cy2


def dontcare_bbox(mask_box: np.ndarray, corners_cam: np.ndarray | None, K: np.ndarray,
                  width: int, height: int) -> tuple[float, float, float, float] | None:
    """The 2D box of an animal that is not written: its mask's box ``mask_box`` (x1, y1,
    x2, y2 pixel index range, ends exclusive; NaN without a mask) at the pixels' edges,
    else the projected extent of its box's camera-frame corners ``corners_cam (8, 3)``
    (None without a box), clipped to the image; None when it misses the image."""
    mask_box = np.asarray(mask_box, dtype=float)
    if np.isfinite(mask_box).all():
        extent = tuple(float(v) - 0.5 for v in mask_box)
    elif corners_cam is not None:
        extent = image_extent(corners_cam, K)
    else:
        return None
    return None if extent is None else _clipped(extent, width, height)


def dontcare_line(bbox: tuple[float, float, float, float]) -> str:
    """KITTI's DontCare label line for a 2D box: the placeholders of its own files."""
    return (f"{DONTCARE} -1 -1 -10 " + " ".join(_fixed(v, 2) for v in bbox)
            + " -1 -1 -1 -1000 -1000 -1000 -10")


def box_object(box: OrientedBoxes, world2cam: np.ndarray, R0_rect: np.ndarray, K: np.ndarray,
               width: int, height: int, class_name: str, occlusion_pct: float
               ) -> tuple[KittiObject | None, str]:
    """One box (a length-1 `OrientedBoxes`) as a KITTI object, or None and why not
    ("behind", "outside"); the second value is "" when written."""
    K = np.asarray(K, dtype=float)
    center_cam = transform_points(world2cam, box.center)[0]
    center_rect = R0_rect @ center_cam
    if center_cam[2] <= 0 or center_rect[2] <= 0:
        return None, "behind"
    corners_cam = transform_points(world2cam, box.corners()[0])
    extent = image_extent(corners_cam, K)
    clipped = None if extent is None else _clipped(extent, width, height)
    if extent is None or clipped is None:
        return None, "outside"
    x1, y1, x2, y2 = extent
    cx1, cy1, cx2, cy2 = clipped
    area = (x2 - x1) * (y2 - y1)
    truncated = min(max(1.0 - (cx2 - cx1) * (cy2 - cy1) / area, 0.0), 1.0) if area > 0 else 0.0
    length, w, h = (float(v) for v in box.dims[0])
    R_rect = R0_rect @ world2cam[:3, :3] @ box.rotation[0]
    heading = R_rect[:, 0]
    ry = wrap_angle(-math.atan2(heading[2], heading[0]))
    location = center_rect + np.array([0.0, h / 2, 0.0])
    alpha = wrap_angle(ry - math.atan2(location[0], location[2]))
    obj = KittiObject(class_token(class_name), truncated, occluded_level(occlusion_pct), alpha,
                      (cx1, cy1, cx2, cy2), (h, w, length),
                      (float(location[0]), float(location[1]), float(location[2])), ry)
    return obj, ""


def tilt_deg(box: OrientedBoxes, world2cam: np.ndarray, R0_rect: np.ndarray) -> float:
    """The angle between a box's top axis and the rectified up (-y), degrees."""
    top = (R0_rect @ world2cam[:3, :3] @ box.rotation[0])[:, 2]
    return math.degrees(math.acos(min(max(-float(top[1]), -1.0), 1.0)))


def velodyne_points(camera: FrameCamera, layout: Cut3rLayout, artifacts: ArtifactStore,
                    scale: float = 1.0) -> np.ndarray:
    """The frame's reconstruction points in its camera frame, (M, 4) float32 x y z 1, in
    the export's lengths: ``scale`` is what the camera's position was multiplied by
    (`VideoExport.scale`), which the depth artifact, in reconstruction units, is not."""
    if camera.depth_artifact is None:
        raise ExportError(f"frame {camera.frame} has no depth artifact: export without "
                          "velodyne points")
    arrays = artifacts.get_arrays(ArtifactRef(sha256=camera.depth_artifact, kind="npz",
                                              nbytes=0))
    cam2world = np.array(camera.cam2world, dtype=float)
    cam2world[:3, 3] /= scale
    recon = Reconstruction(camera.frame, arrays["depth"], arrays["conf"], cam2world,
                           camera.model_K, layout)
    s = VELODYNE_STRIDE
    world = recon.points_world()[::s, ::s].reshape(-1, 3)
    depth = np.asarray(arrays["depth"], dtype=float)[::s, ::s].ravel()
    conf = np.asarray(arrays["conf"], dtype=float)[::s, ::s].ravel()
    keep = np.isfinite(world).all(axis=1) & np.isfinite(depth) & (depth > 0) & (conf >= 1)
    cam = scale * transform_points(invert_pose(cam2world), world[keep])
    out = np.ones((len(cam), 4), dtype=np.float32)
    out[:, :3] = cam
    return out


@dataclass
class _Sample:
    video: VideoExport
    camera: FrameCamera
    R0_rect: np.ndarray
    objects: list[KittiObject]
    dontcare: list[tuple[float, float, float, float]]


def _video_samples(video: VideoExport, counts: dict[str, float], policy: str) -> list[_Sample]:
    samples = []
    unlabelled = video.unlabelled
    for frame in sorted(set(int(f) for f in video.frames)):
        camera = video.cameras[frame]
        rows = video.rows_at(frame)
        boxes = video.boxes[rows]
        R0 = rectification(frame_up_cam(camera, boxes))
        world2cam = invert_pose(camera.cam2world)
        objects, dontcare = [], []
        skipped = {"behind": 0, "outside": 0}
        tilt = 0.0
        for row in rows:
            box = video.boxes[int(row)]
            obj, why = box_object(box, world2cam, R0, camera.K, video.width, video.height,
                                  video.classes[row], float(video.occlusion_pct[row]))
            if obj is None:
                skipped[why] += 1
                # Still in the picture (its mask, or the part in front of the camera): an
                # animal this sample would otherwise call background.
                region = dontcare_bbox(video.bbox2d[row],
                                       transform_points(world2cam, box.corners()[0]),
                                       camera.K, video.width, video.height)
                if region is not None:
                    dontcare.append(region)
                continue
            tilt = max(tilt, tilt_deg(box, world2cam, R0))
            objects.append(obj)
        if objects:
            for j in unlabelled.rows_at(frame):
                other = unlabelled.box(int(j))
                corners = (None if other is None
                           else transform_points(world2cam, other.corners()[0]))
                region = dontcare_bbox(unlabelled.bbox2d[j], corners, camera.K, video.width,
                                       video.height)
                if region is not None:
                    dontcare.append(region)
            if dontcare and policy == "skip-frame":
                counts["skipped_frames"] += 1
                continue
        counts["behind"] += skipped["behind"]
        counts["outside"] += skipped["outside"]
        if objects:
            counts["tilt"] = max(counts["tilt"], tilt)
            counts["dontcare"] += len(dontcare)
            samples.append(_Sample(video, camera, R0, objects, dontcare))
    return samples


def export_kitti(data: ExportSet, out_dir: Path, *, store_path: Path,
                 velodyne: bool = False, unlabelled: str = "ignore") -> KittiResult:
    """Write ``data`` as a KITTI 3D object ``training/`` split under ``out_dir`` (a new or
    empty folder); ``velodyne`` adds the reconstruction points (read from ``store_path``).
    The animals of a written frame that are not written become DontCare lines
    (``unlabelled="ignore"``), or the frame is left out (``"skip-frame"``)."""
    policy = unlabelled_policy(unlabelled)
    out_dir = prepare_out_dir(out_dir)
    root = out_dir / "training"
    dirs = {name: root / name for name in ("image_2", "label_2", "calib")
            + (("velodyne",) if velodyne else ())}
    for d in dirs.values():
        d.mkdir(parents=True, exist_ok=True)
    artifacts = ArtifactStore(Path(store_path) / "artifacts") if velodyne else None
    counts: dict[str, float] = {"behind": 0, "outside": 0, "tilt": 0.0, "dontcare": 0,
                                "skipped_frames": 0}
    mapping = io.StringIO()
    writer = csv.writer(mapping, lineterminator="\n")
    writer.writerow(["index", "video_id", "frame", "source_frame"])
    index = n_boxes = n_videos = 0
    for video in data.videos:
        samples = _video_samples(video, counts, policy)
        if not samples:
            continue
        n_videos += 1
        names = {}
        for sample in samples:
            name = f"{index:06d}"
            names[sample.camera.frame] = name
            index += 1
            n_boxes += len(sample.objects)
            writer.writerow([name, video.video_id, sample.camera.frame,
                             sample.camera.source_frame])
            lines = [o.line() for o in sample.objects] + [dontcare_line(b)
                                                          for b in sample.dontcare]
            (dirs["label_2"] / f"{name}.txt").write_text(
                "".join(line + "\n" for line in lines), encoding="utf-8")
            (dirs["calib"] / f"{name}.txt").write_text(
                calib_text(sample.camera.K, sample.R0_rect), encoding="utf-8")
            if artifacts is not None:
                points = velodyne_points(sample.camera, video.layout, artifacts, video.scale)
                (dirs["velodyne"] / f"{name}.bin").write_bytes(points.tobytes())
        wanted = [SampledFrame(s.camera.frame, s.camera.source_frame, s.camera.t)
                  for s in samples]
        for decoded in read_frames(video.path, wanted):
            bgr = cv2.cvtColor(decoded.rgb, cv2.COLOR_RGB2BGR)
            path = dirs["image_2"] / f"{names[decoded.frame]}.png"
            if not cv2.imwrite(str(path), bgr, [cv2.IMWRITE_PNG_COMPRESSION, 3]):
                raise ExportError(f"{path}: OpenCV could not write the image")
    (root / "mapping.csv").write_text(mapping.getvalue(), encoding="utf-8")
    result = KittiResult.of(out_dir, n_boxes, n_videos, int(counts["dontcare"]),
                            int(counts["skipped_frames"]))
    return dataclasses.replace(result, n_behind=int(counts["behind"]),
                               n_outside=int(counts["outside"]),
                               max_tilt_deg=float(counts["tilt"]))
