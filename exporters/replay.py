"""``wildlift replay``: one Rerun recording (.rrd) of the selected videos, to scrub in the
Rerun viewer: the frames, masks, cameras, point clouds, 3D boxes, trajectories, per-face
quality and the annotation history.

Entity layout, per video ``V`` (every path under ``/world/V``; the reconstruction's world,
scale and all, is the video's own):

| entity | what | when |
|---|---|---|
| ``/world`` | ``ViewCoordinates.RDF`` (the world is roughly the first camera's, OpenCV) | static |
| ``/world/V`` | ``AnnotationContext``: class id per species (0 = background), colours | static |
| ``/world/V/camera`` | ``Transform3D`` cam2world (translation, quaternion xyzw) | frame |
| ``/world/V/camera/image`` | ``Pinhole`` (K at video size, RDF) and the frame (JPEG) | frame |
| ``/world/V/camera/image/segmentation`` | ``SegmentationImage`` of species ids | frame |
| ``/world/V/points`` | ``Points3D``: the frame's pointmap, <= max_points, image colours | frame |
| ``/world/V/boxes`` | ``Boxes3D``: the effective semantic boxes, "track N" labels | frame |
| ``/world/V/heading`` | ``Arrows3D``: centre to past the front face (box +x), per box | frame |
| ``/world/V/trajectories`` | ``LineStrips3D``: each track's centres up to the frame | frame |
| ``/world/V/quality/track_T/FACE`` | ``Scalars``: the face's Q from ``face_visibility`` | frame |
| ``/world/V/history`` | ``TextLog`` + ``AnyValues`` (actor, event_type, before, after) | edit |

Timelines: ``frame`` (sequence: the sampled frame), ``time`` (duration: the camera's t in
seconds) and ``edit`` (sequence: the history row's global log position). Every per-frame
entity is logged at every sampled frame with all its fields (empty when nothing is
there), so nothing from an earlier frame lingers in the viewer's latest-at view.

The recording's application id is "wildlift" and its recording id a UUID derived from the
store's log position and the videos (ids and content hashes): the same store gives the
same recording id and the same entities. The file itself is not byte-identical between
runs: Rerun stamps row ids and log times.
"""

from __future__ import annotations

import json
import os
import uuid
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from exporters.source import ExportResult, ExportSet, FrameCamera, VideoExport, load_export
from store import ArtifactRef, ArtifactStore
from wildlift.errors import InputError
from wildlift.geometry import OrientedBoxes, matrix_to_quat, wxyz_to_xyzw
from wildlift.io import rle as rle_codec
from wildlift.rt.types import Reconstruction
from wildlift.rt.video import SampledFrame, read_frames
from wildlift.session import as_session

APPLICATION_ID = "wildlift"
JPEG_QUALITY = 90

# Species colours (RGB), in class-id order (1, 2, ...); they repeat past ten species.
_PALETTE = ((230, 159, 0), (86, 180, 233), (0, 158, 115), (240, 228, 66), (0, 114, 178),
            (213, 94, 0), (204, 121, 167), (153, 153, 153), (255, 255, 255), (120, 60, 200))


TRAIL_FRAMES = 300
"""Sampled frames of a track's path drawn behind it (30 s at 10 frames a second): each
frame logs the trails anew, so an unbounded trail grows with the square of a flight."""


def replay(store_path: Path, out_rrd: Path, *, videos: Sequence[str] = (),
           max_points: int = 20_000, trail: int = TRAIL_FRAMES) -> ExportResult:
    """Write the Rerun recording of ``videos`` (default: every video with cameras) to
    ``out_rrd`` (replaced if it exists; written beside it first, then renamed). Each
    frame's point cloud is cut to at most ``max_points`` points (0: no clouds), and each
    track's trajectory to its last ``trail`` frames (0: the whole path so far)."""
    if max_points < 0:
        raise InputError(f"--max-points must be >= 0, got {max_points}")
    if trail < 0:
        raise InputError(f"--trail must be >= 0, got {trail}")
    store_path, out_rrd = Path(store_path), Path(out_rrd)
    export = load_export(store_path, videos)
    history, quality, hashes = _store_rows(store_path, export)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id(export, hashes))
    out_rrd.parent.mkdir(parents=True, exist_ok=True)
    partial = out_rrd.with_name(out_rrd.name + ".partial")
    rec.save(partial, default_blueprint=_blueprint(export))
    try:
        rec.log("/world", rr.ViewCoordinates.RDF, static=True)
        artifacts = ArtifactStore(store_path / "artifacts")
        for video in export.videos:
            _log_video(rec, video, artifacts, max_points, trail)
            _log_quality(rec, video, quality.get(video.video_id, []))
            _log_history(rec, video, history.get(video.video_id, []))
        rec.flush()
    except BaseException:
        rec.disconnect()
        partial.unlink(missing_ok=True)
        raise
    rec.disconnect()
    os.replace(partial, out_rrd)
    return ExportResult(out_rrd.parent, [out_rrd], export.n_boxes, len(export.videos))


def recording_id(export: ExportSet, hashes: dict[str, str]) -> str:
    """A UUID (v5) from the log position the views reflected and the videos exported."""
    key = ";".join([str(export.position)] + [f"{v.video_id}={hashes.get(v.video_id, '')}"
                                             for v in export.videos])
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"wildlift-replay:{key}"))


def video_root(video_id: str) -> str:
    """The entity path of a video: ``/world/<video_id>`` (escaped for Rerun)."""
    return f"/world/{rr.escape_entity_path_part(video_id)}"


def box_archetypes(boxes: OrientedBoxes, track_ids: Sequence[int], class_ids: Sequence[int]
                   ) -> tuple[rr.Boxes3D, rr.Arrows3D]:
    """The boxes (centre, half sizes, xyzw quaternion; labels "track N") and their heading
    arrows (from the centre along the box's +x, the front, to a quarter length past the
    front face), both with every field set so that an empty frame clears the last one."""
    labels = [f"track {int(t)}" for t in track_ids]
    ids = np.asarray(class_ids, dtype=np.uint16)
    quats = [rr.Quaternion(xyzw=q) for q in wxyz_to_xyzw(boxes.quat_wxyz)]
    front = boxes.rotation[:, :, 0] * (0.75 * boxes.dims[:, :1])  # (N, 3) world
    return (rr.Boxes3D.from_fields(clear_unset=True, centers=boxes.center,
                                   half_sizes=boxes.dims / 2, quaternions=quats,
                                   labels=labels, class_ids=ids, fill_mode="majorwireframe"),
            rr.Arrows3D.from_fields(clear_unset=True, origins=boxes.center, vectors=front,
                                    class_ids=ids))


# --- reading ---------------------------------------------------------------------------


def _store_rows(store_path: Path, export: ExportSet
                ) -> tuple[dict[str, list[dict[str, Any]]], dict[str, list[dict[str, Any]]],
                           dict[str, str]]:
    """History rows and face Q rows per video (up to the export's position), and the
    videos' content hashes."""
    ids = [v.video_id for v in export.videos]
    history: dict[str, list[dict[str, Any]]] = defaultdict(list)
    quality: dict[str, list[dict[str, Any]]] = defaultdict(list)
    if not ids:
        return history, quality, {}
    marks = ", ".join("?" for _ in ids)
    with as_session(store_path).reading() as opened:
        hashes = {r["video_id"]: r["sha256"] for r in opened.query(
            f"SELECT video_id, sha256 FROM videos WHERE video_id IN ({marks})", ids
        ).to_pylist()}
        for r in opened.query(
                "SELECT video_id, track_id, frame, global_position, actor, event_type, before, "
                f"after FROM history WHERE video_id IN ({marks}) AND global_position <= ? "
                "ORDER BY global_position, track_id, frame", [*ids, export.position]
        ).to_pylist():
            history[r["video_id"]].append(r)
        for r in opened.query(
                "SELECT video_id, track_id, face, frame, q FROM face_visibility WHERE "
                f"video_id IN ({marks}) AND q IS NOT NULL ORDER BY video_id, track_id, face, "
                "frame", ids).to_pylist():
            quality[r["video_id"]].append(r)
    return history, quality, hashes


def _species(video: VideoExport) -> list[str]:
    return sorted(set(video.classes))


def _depth_points(artifacts: ArtifactStore, video: VideoExport, camera: FrameCamera
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """The frame's pointmap ``points_world (M, 3)`` and each point's model pixel (M,)
    (row-major index), for pixels of finite positive depth; None without depth."""
    if camera.depth_artifact is None:
        return None
    arrays = artifacts.get_arrays(ArtifactRef(sha256=camera.depth_artifact, kind="npz",
                                              nbytes=0))
    recon = Reconstruction(camera.frame, arrays["depth"], arrays["conf"], camera.cam2world,
                           camera.model_K, video.layout)
    points = recon.points_world().reshape(-1, 3)
    depth = np.asarray(recon.depth, dtype=float).reshape(-1)
    keep = np.nonzero(np.isfinite(depth) & (depth > 0) & np.isfinite(points).all(axis=1))[0]
    return points[keep], keep


# --- logging ---------------------------------------------------------------------------


def _blueprint(export: ExportSet) -> rrb.Blueprint:
    tabs = []
    for video in export.videos:
        root = video_root(video.video_id)
        tabs.append(rrb.Horizontal(
            rrb.Spatial3DView(name=f"{video.video_id} 3D", origin=root),
            rrb.Vertical(
                rrb.Spatial2DView(name="frame", origin=f"{root}/camera/image"),
                rrb.TimeSeriesView(name="face quality", origin=f"{root}/quality"),
                rrb.TextLogView(name="history", origin=f"{root}/history")),
            column_shares=[3, 2], name=video.video_id))
    return rrb.Blueprint(rrb.Tabs(*tabs) if tabs else rrb.Spatial3DView(origin="/world"),
                         collapse_panels=False)


def _log_video(rec: rr.RecordingStream, video: VideoExport, artifacts: ArtifactStore,
               max_points: int, trail: int) -> None:
    root = video_root(video.video_id)
    species = _species(video)
    class_of = {name: i + 1 for i, name in enumerate(species)}
    rec.log(root, rr.AnnotationContext(
        [rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0, 0))]
        + [rr.AnnotationInfo(id=class_of[s], label=s, color=_PALETTE[i % len(_PALETTE)])
           for i, s in enumerate(species)]), static=True)
    class_ids = np.array([class_of[c] for c in video.classes], dtype=np.uint16)
    seg_dtype = np.uint8 if len(species) < 256 else np.uint16
    source_pixels = video.layout.source_pixels()  # (H'*W',) flat video pixel per model pixel
    trails = _trails(video)
    cameras = [video.cameras[f] for f in sorted(video.cameras)]
    sampled = [SampledFrame(c.frame, c.source_frame, c.t) for c in cameras]
    plane = None
    for decoded in read_frames(video.path, sampled):  # streamed: one frame in memory
        camera, rgb = video.cameras[decoded.frame], decoded.rgb
        rec.set_time("frame", sequence=camera.frame)
        rec.set_time("time", duration=camera.t)
        rows = video.rows_at(camera.frame)
        cloud = _depth_points(artifacts, video, camera) if max_points else None
        if plane is None:
            plane = _plane_distance(video, camera, cloud)
        _log_camera(rec, root, video, camera, rgb, plane)
        rec.log(f"{root}/camera/image/segmentation",
                rr.SegmentationImage(_segmentation(video, rows, class_ids, seg_dtype)))
        if max_points:
            rec.log(f"{root}/points", _cloud(cloud, rgb, source_pixels, camera.frame,
                                             max_points))
        boxes, arrows = box_archetypes(video.boxes[rows], video.track_ids[rows],
                                       class_ids[rows])
        rec.log(f"{root}/boxes", boxes)
        rec.log(f"{root}/heading", arrows)
        rec.log(f"{root}/trajectories", _trajectories(trails, camera.frame, class_of, trail))
    rec.reset_time()


def _log_camera(rec: rr.RecordingStream, root: str, video: VideoExport, camera: FrameCamera,
                rgb: np.ndarray, plane: float) -> None:
    c2w = camera.cam2world
    q_xyzw = wxyz_to_xyzw(matrix_to_quat(c2w[:3, :3]))
    rec.log(f"{root}/camera", rr.Transform3D(translation=c2w[:3, 3],
                                            quaternion=rr.Quaternion(xyzw=q_xyzw)))
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise InputError(f"{video.video_id}: frame {camera.frame} cannot be encoded as JPEG")
    rec.log(f"{root}/camera/image",
            rr.Pinhole(image_from_camera=camera.K, width=video.width, height=video.height,
                       camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=plane),
            rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg"))


def _plane_distance(video: VideoExport, camera: FrameCamera,
                    cloud: tuple[np.ndarray, np.ndarray] | None) -> float:
    """Where the viewer draws the image in 3D: a tenth of the first frame's median scene
    distance (reconstruction units), else of the median box distance, else 1."""
    centre = camera.cam2world[:3, 3]
    if cloud is not None and len(cloud[0]):
        return float(0.1 * np.median(np.linalg.norm(cloud[0] - centre, axis=1)))
    if len(video.boxes):
        return float(0.1 * np.median(np.linalg.norm(video.boxes.center - centre, axis=1)))
    return 1.0


def _segmentation(video: VideoExport, rows: np.ndarray, class_ids: np.ndarray,
                  dtype: type) -> np.ndarray:
    """(H, W) species ids of the tracked masks at the frame (later tracks on top)."""
    labels = np.zeros((video.height, video.width), dtype=dtype)
    for i in rows:
        counts = video.rles[i]
        if counts is not None:
            mask = rle_codec.decode({"size": [video.height, video.width], "counts": counts})
            labels[mask] = class_ids[i]
    return labels


def _cloud(cloud: tuple[np.ndarray, np.ndarray] | None, rgb: np.ndarray,
           source_pixels: np.ndarray, frame: int, max_points: int) -> rr.Points3D:
    """At most ``max_points`` of the frame's points, drawn without replacement by a
    generator seeded with the frame (deterministic), coloured by the video pixel."""
    if cloud is None or not len(cloud[0]):
        return rr.Points3D.from_fields(clear_unset=True, positions=np.zeros((0, 3)),
                                       colors=np.zeros((0, 3), dtype=np.uint8))
    points, pixels = cloud
    if len(points) > max_points:
        pick = np.sort(np.random.default_rng(frame).choice(len(points), max_points,
                                                           replace=False))
        points, pixels = points[pick], pixels[pick]
    colors = rgb.reshape(-1, 3)[source_pixels[pixels]]
    return rr.Points3D.from_fields(clear_unset=True, positions=points.astype(np.float32),
                                   colors=colors)


def _trails(video: VideoExport) -> list[tuple[int, str, np.ndarray, np.ndarray]]:
    """Per track (id order): id, class, frames (K,) and centres (K, 3) in frame order."""
    out = []
    for track in np.unique(video.track_ids):
        rows = np.nonzero(video.track_ids == track)[0]
        rows = rows[np.argsort(video.frames[rows], kind="stable")]
        out.append((int(track), video.classes[rows[0]], video.frames[rows],
                    video.boxes.center[rows]))
    return out


def _trajectories(trails: list[tuple[int, str, np.ndarray, np.ndarray]], frame: int,
                  class_of: dict[str, int], trail: int) -> rr.LineStrips3D:
    """Each track's centres at frames <= ``frame``, the last ``trail`` of them (all for
    0), for tracks with two or more."""
    strips, labels, ids = [], [], []
    for track, name, frames, centers in trails:
        shown = frames <= frame
        if trail:
            shown &= frames > frame - trail
        upto = centers[shown]
        if len(upto) >= 2:
            strips.append(upto)
            labels.append(f"track {track}")
            ids.append(class_of[name])
    return rr.LineStrips3D.from_fields(clear_unset=True, strips=strips, labels=labels,
                                       class_ids=np.array(ids, dtype=np.uint16))


def _log_quality(rec: rr.RecordingStream, video: VideoExport, rows: list[dict[str, Any]]
                 ) -> None:
    """One scalar series per (track, face): Q at each sampled frame with a camera."""
    root = video_root(video.video_id)
    series: dict[tuple[int, str], list[tuple[int, float]]] = defaultdict(list)
    for r in rows:
        if r["frame"] in video.cameras:
            series[(r["track_id"], r["face"])].append((r["frame"], float(r["q"])))
    for (track, face), points in sorted(series.items()):
        frames = [f for f, _ in points]
        rec.send_columns(
            f"{root}/quality/track_{track}/{rr.escape_entity_path_part(face)}",
            indexes=[rr.TimeColumn("frame", sequence=frames),
                     rr.TimeColumn("time", duration=[video.cameras[f].t for f in frames])],
            columns=rr.Scalars.columns(scalars=[q for _, q in points]))


def _log_history(rec: rr.RecordingStream, video: VideoExport, rows: list[dict[str, Any]]
                 ) -> None:
    """Each history row as a text line on the ``edit`` timeline at its log position."""
    path = f"{video_root(video.video_id)}/history"
    for r in rows:
        rec.reset_time()
        rec.set_time("edit", sequence=r["global_position"])
        where = " ".join(f"{k} {r[k]}" for k in ("track_id", "frame") if r[k] is not None)
        text = (f"{r['event_type']} {where} by {r['actor']}: "
                f"{_compact(r['before'])} -> {_compact(r['after'])}")
        rec.log(path, rr.TextLog(text, level="INFO"),
                rr.AnyValues(actor=r["actor"], event_type=r["event_type"],
                             before=r["before"] or "null", after=r["after"] or "null",
                             track_id=r["track_id"], frame=r["frame"]))
    rec.reset_time()


def _compact(value: str | None) -> str:
    """A JSON value with floats cut to 4 significant digits (for the text line only)."""
    if value is None:
        return "none"

    def short(x: Any) -> Any:
        if isinstance(x, float):
            return float(f"{x:.4g}")
        if isinstance(x, list):
            return [short(v) for v in x]
        if isinstance(x, dict):
            return {k: short(v) for k, v in x.items()}
        return x

    return json.dumps(short(json.loads(value)), separators=(",", ":"))
