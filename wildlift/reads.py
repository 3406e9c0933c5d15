"""The read layer: what stages, the box tool, the exporters and eval read from the views.

Every read of a video, its reconstruction, its latest runs, its tracked detections and
its boxes goes through these functions, so each view's column names are written here and
in the projector that defines the table (`wildlift.views`), nowhere else. Each function
takes the operation's `Session` and reads inside its ``reading()`` (or its own, outside
one): wrap several reads in one ``with session.reading():`` to read them at one log
position.

One rule joins a box to its camera and mask (docs/architecture.md §7):

- **camera**: the frame's camera in the ``frames`` view (the latest reconstruction run);
  a box on a frame without one has ``has_camera`` False and NaN camera arrays. Each caller
  says what that means: exports leave such rows out, viewpoint scoring refuses them.
- **gravity**: ``up`` for every frame when every sampled frame of the video has the
  gimbal's pitch (the fit's vertical), else none.
- **mask**: that of the detection the box was fitted to: the not-dropped detection of the
  box's ``det_track_id`` at its frame, the lowest ``det_id`` where several.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from store import ArtifactRef, ArtifactStore
from wildlift.errors import InputError
from wildlift.geometry import OrientedBoxes
from wildlift.geometry.gravity import up_world
from wildlift.io.cut3r import Cut3rLayout
from wildlift.rt.types import Reconstruction
from wildlift.rt.video import SampledFrame
from wildlift.session import SessionLike, as_session
from wildlift.viewpoint.visibility import semantic_boxes

# --- videos ------------------------------------------------------------------------------


@dataclass(frozen=True)
class VideoRecord:
    """A registered video and its sampled frames (frame order)."""

    video_id: str
    path: Path
    width: int
    height: int
    fps: float
    species_prompt: tuple[str, ...]
    frames: list[SampledFrame]
    n_frames: int = 0
    """The file's frame count, as decoding counted it (0 where unknown)."""


def known_videos(store: SessionLike) -> dict[str, dict[str, Any]]:
    """``{video_id: {path, sha256}}`` of the store's videos ({} for a store not made yet)."""
    session = as_session(store)
    if not session.exists():
        return {}
    return {r.pop("video_id"): r for r in session.rows(
        "SELECT video_id, path, sha256 FROM videos ORDER BY video_id")}


def video(store: SessionLike, video_id: str, *, need_file: bool = True) -> VideoRecord:
    """The registered video and its sampled frames; a video not in the store, or (with
    ``need_file``, for stages that read its frames) whose file has moved, is an
    `InputError`."""
    session = as_session(store)
    with session.reading():
        rows = session.rows("SELECT path, width, height, fps, species_prompt, n_frames "
                            "FROM videos WHERE video_id = ?", [video_id])
        if not rows:
            known = sorted(known_videos(session))
            has = f"it has {', '.join(known[:8])}" if known else "it has none yet"
            raise InputError(f"video {video_id!r} is not in the store ({has}); run "
                             "`wildlift ingest` first")
        frames = session.rows("SELECT frame, source_frame, t FROM frames WHERE video_id = ? "
                              "ORDER BY frame", [video_id])
    v = rows[0]
    path = Path(v["path"])
    if need_file and not path.is_file():
        raise InputError(f"{path}: the video of {video_id!r} has moved; ingest it again")
    prompt = tuple(s.strip() for s in (v["species_prompt"] or "").split(",") if s.strip())
    return VideoRecord(video_id, path, v["width"], v["height"], v["fps"], prompt,
                       [SampledFrame(f["frame"], f["source_frame"], f["t"]) for f in frames],
                       int(v["n_frames"] or 0))


# --- runs --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Run:
    """A stage's run as the ``rt_runs`` view has it."""

    run_id: str
    stage: str
    backend: str | None
    settings: dict[str, Any]
    global_position: int


def latest_run(store: SessionLike, video_id: str, stage: str) -> Run | None:
    """The video's latest run of ``stage`` (ingest, reconstruct, segment, track, fit,
    viewpoints), None when it has none."""
    session = as_session(store)
    rows = session.rows("SELECT run_id, stage, backend, settings, global_position FROM rt_runs "
                        "WHERE video_id = ? AND stage = ? ORDER BY global_position DESC LIMIT 1",
                        [video_id, stage])
    if not rows:
        return None
    r = rows[0]
    return Run(r["run_id"], r["stage"], r["backend"], json.loads(r["settings"] or "{}"),
               r["global_position"])


def stages_run(store: SessionLike, video_id: str) -> list[str]:
    """The stages the video has runs of, sorted."""
    session = as_session(store)
    return [r["stage"] for r in session.rows(
        "SELECT DISTINCT stage FROM rt_runs WHERE video_id = ? ORDER BY stage", [video_id])]


# --- reconstruction ----------------------------------------------------------------------


@dataclass(frozen=True)
class FrameCamera:
    """One sampled frame's camera: ``cam2world (4, 4)`` to the reconstruction's world,
    ``K (3, 3)`` at the video's resolution, ``model_K (3, 3)`` at the model's, ``up_world
    (3,)`` gravity's opposite from the gimbal (None without it), the gimbal's yaw in
    degrees (None without it) and the model-resolution depth artifact."""

    frame: int
    source_frame: int
    t: float
    cam2world: np.ndarray
    K: np.ndarray
    up_world: np.ndarray | None
    depth_artifact: str | None
    model_K: np.ndarray
    gimbal_yaw: float | None = None


@dataclass(frozen=True)
class ReconstructionRun:
    """The video's latest reconstruction: its run, the model layout and each frame's
    camera; `load` reads a frame's depth when it is needed (a video's depth maps together
    would not fit in memory)."""

    run_id: str
    layout: Cut3rLayout
    cameras: dict[int, FrameCamera]
    artifacts: ArtifactStore

    def load(self, frame: int) -> Reconstruction:
        camera = self.cameras.get(frame)
        if camera is None or camera.depth_artifact is None:
            raise InputError(f"frame {frame} has no reconstruction")
        arrays = self.artifacts.get_arrays(ArtifactRef(sha256=camera.depth_artifact,
                                                       kind="npz", nbytes=0))
        return Reconstruction(frame, arrays["depth"], arrays["conf"], camera.cam2world,
                              camera.model_K, self.layout)


def cameras(store: SessionLike, video_id: str, width: int, height: int
            ) -> tuple[str | None, Cut3rLayout | None, dict[int, FrameCamera]]:
    """The latest reconstruction's run id, model layout and the cameras of the frames
    that have one (frame order); (None, None, {}) before any reconstruction."""
    session = as_session(store)
    rows = session.rows(
        "SELECT frame, source_frame, t, cam2world, K, model_width, model_height, "
        "gimbal_pitch, gimbal_roll, gimbal_yaw, depth_artifact, recon_run_id FROM frames "
        "WHERE video_id = ? ORDER BY frame", [video_id])
    gimbal = bool(rows) and all(r["gimbal_pitch"] is not None for r in rows)
    yaw = gimbal and all(r["gimbal_yaw"] is not None for r in rows)
    rows = [r for r in rows if r["cam2world"] is not None and r["K"] is not None]
    if not rows:
        return None, None, {}
    layout = Cut3rLayout.for_frame(width, height,
                                   max(rows[0]["model_width"], rows[0]["model_height"]))
    out = {}
    for r in rows:
        c2w = np.asarray(r["cam2world"], dtype=float).reshape(4, 4)
        model_K = np.asarray(r["K"], dtype=float).reshape(3, 3)
        up = up_world(c2w, r["gimbal_pitch"], r["gimbal_roll"] or 0.0) if gimbal else None
        out[r["frame"]] = FrameCamera(r["frame"], r["source_frame"], r["t"], c2w,
                                      layout.original_intrinsics(model_K), up,
                                      r["depth_artifact"], model_K,
                                      float(r["gimbal_yaw"]) if yaw else None)
    return rows[0]["recon_run_id"], layout, out


def reconstruction(store: SessionLike, record: VideoRecord) -> ReconstructionRun:
    """The video's latest reconstruction; an `InputError` when a frame has none."""
    session = as_session(store)
    rows = session.rows("SELECT count(*) AS n, count(recon_run_id) AS done FROM frames "
                        "WHERE video_id = ?", [record.video_id])[0]
    if not rows["n"] or rows["done"] < rows["n"]:
        raise InputError(f"video {record.video_id!r} has no reconstruction; run "
                         "`wildlift reconstruct` first")
    run_id, layout, by_frame = cameras(session, record.video_id, record.width, record.height)
    assert run_id is not None and layout is not None
    return ReconstructionRun(run_id, layout, by_frame, session.artifacts)


# --- detections --------------------------------------------------------------------------


def detections(store: SessionLike, video_id: str, *, tracked: bool = False
               ) -> list[dict[str, Any]]:
    """The video's detections (frame, det_id order): ``frame, det_id, class, score, rle,
    track_id, dropped, seg_run_id``; with ``tracked`` only those the tracker assigned."""
    session = as_session(store)
    where = " AND track_id IS NOT NULL" if tracked else ""
    return session.rows("SELECT frame, det_id, class, score, rle, track_id, dropped, "
                        f"seg_run_id FROM detections WHERE video_id = ?{where} "
                        "ORDER BY frame, det_id", [video_id])


def tracked_detections(store: SessionLike, video_id: str) -> list[dict[str, Any]]:
    """`detections` that the tracker assigned to a track."""
    session = as_session(store)
    return detections(session, video_id, tracked=True)


def detection_mask(store: SessionLike, video_id: str, frame: int, det_track_id: int
                   ) -> str | None:
    """The mask (COCO RLE counts) of the box's detection by the rule above, None if none."""
    session = as_session(store)
    rows = session.rows(
        "SELECT rle FROM detections WHERE video_id = ? AND frame = ? AND track_id = ? AND "
        "dropped IS NULL ORDER BY det_id LIMIT 1", [video_id, frame, det_track_id])
    return rows[0]["rle"] if rows else None


# --- boxes -------------------------------------------------------------------------------

_NO_BOXES = OrientedBoxes(np.zeros((0, 3)), np.ones((0, 3)), np.tile([1.0, 0, 0, 0], (0, 1)))


@dataclass(frozen=True)
class BoxTable:
    """A video's effective boxes, one row per frame x track (N rows, frame then track
    order), with their camera, gravity and mask by the module's rule. Index it with a
    boolean (N,) mask or an index array for a sub-table."""

    video_id: str
    position: int
    """The log position the views reflected when the table was read."""
    frames: np.ndarray
    """(N,) int frame of each row."""
    track_ids: np.ndarray
    """(N,) int."""
    det_track_ids: np.ndarray
    """(N,) int the tracker's track the box was fitted to (its detection's); -1 for a box
    with no detection (one a person set in a gap of the track)."""
    boxes: OrientedBoxes
    """(N) the boxes in their fitted axes, in the reconstruction's world."""
    labels: list[dict[str, str]]
    """(N) ``{front, left, top}``: which signed box axis each face is (``face_labels``)."""
    sources: list[str]
    """(N) ``fitted``, ``interpolated``, ``edited``, ... (the ``boxes`` view's source)."""
    keyframes: list[str | None]
    reviewed: list[str | None]
    """(N) ``accepted``, ``rejected`` or None."""
    has_camera: np.ndarray
    """(N,) bool whether the frame has a camera."""
    cam2world: np.ndarray
    """(N, 4, 4) the frame's pose; NaN without a camera."""
    K: np.ndarray
    """(N, 3, 3) intrinsics at the video's resolution; NaN without a camera."""
    up: np.ndarray | None
    """(N, 3) world up from the gimbal; None when not every frame has it."""
    gimbal_yaw: np.ndarray | None
    """(N,) degrees; None when not every frame has it."""
    rles: list[str | None]
    """(N) the detection's COCO RLE counts at the video's (height, width), None if none."""
    bbox2d: np.ndarray
    """(N, 4) x1, y1, x2, y2 of that mask (pixels, ends exclusive); NaN without one."""
    scores: np.ndarray
    """(N,) the detection's score; NaN without one."""
    selected: np.ndarray
    """(N,) bool whether the ``select`` condition of `box_table` kept the row."""
    occlusion_pct: np.ndarray
    """(N,) the latest viewpoint run's occlusion of the box (WildLIFT-V); NaN if none."""

    def __post_init__(self) -> None:
        n = len(self.frames)
        shapes = {"track_ids": (n,), "det_track_ids": (n,), "has_camera": (n,),
                  "cam2world": (n, 4, 4), "K": (n, 3, 3), "bbox2d": (n, 4), "scores": (n,),
                  "selected": (n,), "occlusion_pct": (n,)}
        if self.up is not None:
            shapes["up"] = (n, 3)
        if self.gimbal_yaw is not None:
            shapes["gimbal_yaw"] = (n,)
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"BoxTable.{name} has shape {getattr(self, name).shape}, "
                                 f"not {shape}")
        for name in ("labels", "sources", "keyframes", "reviewed", "rles"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"BoxTable.{name} has {len(getattr(self, name))} rows, not {n}")
        if len(self.boxes) != n:
            raise ValueError(f"BoxTable.boxes has {len(self.boxes)} rows, not {n}")

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, rows: np.ndarray | Sequence[int]) -> BoxTable:
        index = np.asarray(rows)
        index = np.nonzero(index)[0] if index.dtype == bool else index.astype(np.int64)
        pick = lambda values: [values[i] for i in index]  # noqa: E731
        return BoxTable(
            self.video_id, self.position, self.frames[index], self.track_ids[index],
            self.det_track_ids[index], self.boxes[index] if len(index) else _NO_BOXES,
            pick(self.labels), pick(self.sources), pick(self.keyframes), pick(self.reviewed),
            self.has_camera[index], self.cam2world[index], self.K[index],
            None if self.up is None else self.up[index],
            None if self.gimbal_yaw is None else self.gimbal_yaw[index], pick(self.rles),
            self.bbox2d[index], self.scores[index], self.selected[index],
            self.occlusion_pct[index])

    def semantic(self) -> OrientedBoxes:
        """(N) the boxes re-axed so local x is the labelled front, y the left, z the top."""
        return semantic_boxes(self.boxes, self.labels) if len(self) else _NO_BOXES


def box_table(store: SessionLike, video_id: str, *, rejected: bool = False,
              select: str | None = None, occlusion: bool = False) -> BoxTable:
    """The video's effective boxes (rejected ones only with ``rejected``), with cameras,
    gravity and masks joined by the module's rule; ``select`` a SQL condition over
    ``boxes b`` that fills `BoxTable.selected`; ``occlusion`` reads each box's occlusion
    from the latest viewpoint run (else NaN)."""
    session = as_session(store)
    with session.reading() as store:
        v = session.rows("SELECT width, height FROM videos WHERE video_id = ?", [video_id])
        width, height = (v[0]["width"], v[0]["height"]) if v else (1, 1)
        _, _, by_frame = cameras(session, video_id, width, height)
        scored = occlusion and session.rows(
            "SELECT count(*) AS n FROM frame_viewpoints WHERE video_id = ?",
            [video_id])[0]["n"] > 0
        occlusion_sql = ("(SELECT occlusion_pct FROM fvp WHERE fvp.track_id = b.track_id "
                         "AND fvp.frame = b.frame)" if scored else "NULL")
        # The video's rows of each table first: a correlated subquery over a whole table
        # is decorrelated into a join over all of it, every video's masks held at once.
        rows = session.rows(f"""
            WITH d AS (SELECT frame, track_id, det_id, x1, y1, x2, y2, score, rle
                       FROM detections WHERE video_id = ? AND dropped IS NULL),
                 fvp AS (SELECT track_id, frame, occlusion_pct FROM frame_viewpoints
                         WHERE video_id = ?),
                 l AS (SELECT track_id, frame, front, "left", top FROM face_labels
                       WHERE video_id = ?)
            SELECT b.frame, b.track_id, b.det_track_id, b.cx, b.cy, b.cz, b.l, b.w, b.h,
                   b.qw, b.qx, b.qy, b.qz, b.source, b.keyframe, b.reviewed,
                   l.front, l."left", l.top,
                   (SELECT [d.x1, d.y1, d.x2, d.y2, d.score, d.det_id] FROM d
                      WHERE d.frame = b.frame AND d.track_id = b.det_track_id
                      ORDER BY d.det_id LIMIT 1) AS det,
                   (SELECT d.rle FROM d WHERE d.frame = b.frame
                      AND d.track_id = b.det_track_id ORDER BY d.det_id LIMIT 1) AS rle,
                   {occlusion_sql} AS occlusion_pct,
                   coalesce({select or 'TRUE'}, false) AS selected
            FROM boxes b
            JOIN l ON l.track_id = b.track_id AND l.frame = b.frame
            WHERE b.video_id = ? {'' if rejected else
                                  "AND b.reviewed IS DISTINCT FROM 'rejected'"}
            ORDER BY b.frame, b.track_id""", [video_id] * 4)
        position = store.head_position()
    n = len(rows)
    col = {k: [r[k] for r in rows] for k in (rows[0] if rows else ())}
    if n:
        boxes = OrientedBoxes(np.column_stack([col["cx"], col["cy"], col["cz"]]),
                              np.column_stack([col["l"], col["w"], col["h"]]),
                              np.column_stack([col["qw"], col["qx"], col["qy"], col["qz"]]))
    else:
        boxes = _NO_BOXES
    cams = [by_frame.get(f) for f in col.get("frame", [])]
    nan44, nan33 = np.full((4, 4), np.nan), np.full((3, 3), np.nan)
    gravity = bool(by_frame) and all(c.up_world is not None for c in by_frame.values())
    up = (np.array([c.up_world if c is not None else np.full(3, np.nan) for c in cams],
                   dtype=float).reshape(n, 3) if gravity else None)
    with_yaw = bool(by_frame) and all(c.gimbal_yaw is not None for c in by_frame.values())
    yaw = (np.array([c.gimbal_yaw if c is not None else np.nan for c in cams], dtype=float)
           if with_yaw else None)
    det = np.array([r["det"][:5] if r["det"] is not None else [np.nan] * 5 for r in rows],
                   dtype=float).reshape(n, 5)
    return BoxTable(
        video_id=video_id, position=position,
        frames=np.array(col.get("frame", []), dtype=np.int64),
        track_ids=np.array(col.get("track_id", []), dtype=np.int64),
        det_track_ids=np.array([-1 if t is None else t for t in col.get("det_track_id", [])],
                               dtype=np.int64),
        boxes=boxes,
        labels=[{"front": r["front"], "left": r["left"], "top": r["top"]} for r in rows],
        sources=col.get("source", []), keyframes=col.get("keyframe", []),
        reviewed=col.get("reviewed", []),
        has_camera=np.array([c is not None for c in cams], dtype=bool).reshape(n),
        cam2world=np.array([c.cam2world if c else nan44 for c in cams]).reshape(n, 4, 4),
        K=np.array([c.K if c else nan33 for c in cams]).reshape(n, 3, 3),
        up=up, gimbal_yaw=yaw, rles=col.get("rle", []), bbox2d=det[:, :4], scores=det[:, 4],
        selected=np.array(col.get("selected", []), dtype=bool).reshape(n),
        occlusion_pct=np.array([np.nan if x is None else x
                                for x in col.get("occlusion_pct", [])], dtype=float).reshape(n))


def video_scale(store: SessionLike, video_id: str) -> float | None:
    """The video's metres per reconstruction unit from its telemetry (the ``video_scale``
    view, measured by the latest fit); None where it is not known."""
    rows = as_session(store).rows(
        "SELECT metres_per_unit FROM video_scale WHERE video_id = ?", [video_id])
    return float(rows[0]["metres_per_unit"]) if rows else None


def track_classes(store: SessionLike, video_id: str) -> dict[int, str]:
    """``{track_id: class}`` of the video's tracks (`wildlift.views.annotate.track_classes`)."""
    from wildlift.views.annotate import track_classes as by_lineage

    with as_session(store).reading() as opened:
        return by_lineage(opened, video_id)


def fitted_runs(store: SessionLike, video_id: str) -> list[tuple[str, str]]:
    """(fit run, tracking run) of every fit the video's ``box_fits`` holds."""
    return [(r["fit_run_id"], r["track_run_id"]) for r in as_session(store).rows(
        "SELECT DISTINCT fit_run_id, track_run_id FROM box_fits WHERE video_id = ?",
        [video_id])]


def box_detections(store: SessionLike, video_id: str) -> list[dict[str, Any]]:
    """Each box that has its (lifted) detection, by track and frame: ``track_id, frame``,
    the detection's centroid ``x, y, z`` and mask ``rle`` (COCO counts), the box's largest
    dimension ``size`` and the frame's ``cam2world`` (16 values)."""
    return as_session(store).rows("""
        SELECT b.track_id, b.frame, d.centroid_x AS x, d.centroid_y AS y, d.centroid_z AS z,
               d.rle, greatest(b.l, b.w, b.h) AS size, f.cam2world
        FROM boxes b
        JOIN detections d ON d.video_id = b.video_id AND d.frame = b.frame
                         AND d.track_id = b.det_track_id
        JOIN frames f ON f.video_id = b.video_id AND f.frame = b.frame
        WHERE b.video_id = ? AND d.dropped IS NULL AND d.centroid_x IS NOT NULL
        ORDER BY b.track_id, b.frame""", [video_id])


def detection_identities(store: SessionLike, video_id: str) -> dict[tuple[int, int], int]:
    """``{(frame, det_id): track_id}`` of the video's tracked detections as people see
    them now: the track holding the box fitted to the detection, after merges and
    splits (the stitching pass's included); a detection without a box goes with the
    track holding most of its tracker track's boxes, else keeps its tracker track. The
    tracker's own ids are where the boxes are of another tracking run."""
    session = as_session(store)
    with session.reading():
        fitted = session.rows("SELECT DISTINCT track_run_id FROM box_fits WHERE video_id = ?",
                              [video_id])
        latest = session.rows("SELECT DISTINCT track_run_id FROM detections WHERE "
                              "video_id = ? AND track_id IS NOT NULL", [video_id])
        current = len(fitted) == 1 and fitted == latest
        rows = session.rows(f"""
            WITH owner AS (
                SELECT det_track_id, arg_max(track_id, n) AS track_id FROM (
                    SELECT det_track_id, track_id, count(*) AS n FROM boxes
                    WHERE video_id = ? AND det_track_id IS NOT NULL GROUP BY ALL)
                GROUP BY det_track_id)
            SELECT d.frame, d.det_id, {"coalesce(b.track_id, o.track_id, d.track_id)"
                                       if current else "d.track_id"} AS track_id
            FROM detections d
            LEFT JOIN boxes b ON b.video_id = d.video_id AND b.frame = d.frame
                             AND b.det_track_id = d.track_id
            LEFT JOIN owner o ON o.det_track_id = d.track_id
            WHERE d.video_id = ? AND d.track_id IS NOT NULL""", [video_id, video_id])
    return {(r["frame"], r["det_id"]): int(r["track_id"]) for r in rows}
