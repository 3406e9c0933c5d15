"""WildLIFT-V's I/O shell: read the boxes, face labels and cameras, score every frame x
track x face, append one run, and draw the report.

The core is pure (`visibility`, `occlusion`, `coverage`, `directions`); this module only
gathers arrays from the views and turns results into events and pictures.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from store import uuid7
from wildlift import reads
from wildlift.errors import InputError
from wildlift.events import DomainEvent, ViewpointsRan, ViewpointsScored
from wildlift.geometry import OrientedBoxes
from wildlift.io import rle as rle_io
from wildlift.rt.service import append_run
from wildlift.session import SessionLike, as_session
from wildlift.viewpoint.coverage import GradeSettings, frame_grades, summarise_track
from wildlift.viewpoint.directions import body_directions, suggest, wildbook_viewpoint
from wildlift.viewpoint.occlusion import face_occlusion
from wildlift.viewpoint.visibility import (
    VIEW_FACES,
    QualitySettings,
    face_quality,
)

_FACE_SQL = ", ".join(f'l."{c}"' for c in ("front", "left", "top"))


@dataclasses.dataclass(frozen=True)
class ViewpointSettings:
    """Everything a viewpoint run can be told; recorded with the run."""

    quality: QualitySettings = dataclasses.field(default_factory=QualitySettings)
    grades: GradeSettings = dataclasses.field(default_factory=GradeSettings)
    grid: int = 8
    """Occlusion samples per face side (grid x grid rays per face)."""
    suggest_elevation_deg: float = 30.0

    def __post_init__(self) -> None:
        if not isinstance(self.grid, int) or not 1 <= self.grid <= 64:
            raise InputError(f"occlusion grid must be an integer in 1..64, got {self.grid!r}")
        if not 0.0 <= self.suggest_elevation_deg < 90.0:
            raise InputError("suggest_elevation_deg must be in [0, 90)")

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Scene:
    """A video's boxes with their cameras, one row per frame x track (N rows)."""

    video_id: str
    width: int
    height: int
    frames: np.ndarray  # (N,) int
    track_ids: np.ndarray  # (N,) int
    boxes: OrientedBoxes  # (N) semantic boxes
    cam2world: np.ndarray  # (N, 4, 4)
    K: np.ndarray  # (N, 3, 3)
    up: np.ndarray | None  # (N, 3) world up from the gimbal, None without telemetry
    gimbal_yaw: np.ndarray | None  # (N,) degrees
    rles: list[str | None]  # (N) the tracked detection's mask, COCO RLE counts
    as_of_position: int


def load_scene(store: SessionLike, video_id: str) -> Scene:
    """The effective boxes of every track (rejected ones left out) in their semantic axes,
    each with its frame's camera (`wildlift.reads.box_table`), read from one consistent
    state of the views."""
    session = as_session(store)
    with session.reading():
        record = reads.video(session, video_id, need_file=False)
        table = reads.box_table(session, video_id)
    if not len(table):
        raise InputError(f"video {video_id!r} has no boxes; run `wildlift fit` first")
    if not table.has_camera.all():
        raise InputError(f"video {video_id!r}: some boxed frames have no camera; run "
                         "`wildlift reconstruct` first")
    return Scene(video_id, record.width, record.height, table.frames, table.track_ids,
                 table.semantic(), table.cam2world, table.K, table.up, table.gimbal_yaw,
                 table.rles, table.position)


@dataclasses.dataclass(frozen=True)
class FrameScores:
    """Per row of a `Scene` (N) and view face (5)."""

    quality: Any  # FaceQuality
    occlusion_pct: np.ndarray  # (N, 5), NaN where not tested
    occluder: np.ndarray  # (N, 5) track id, 0 where none
    e: np.ndarray  # (N, 5)
    grade: np.ndarray  # (N, 5) letters
    azimuth: np.ndarray  # (N,)
    elevation: np.ndarray  # (N,)
    wildbook: np.ndarray  # (N,)
    occlusion_3d: np.ndarray  # (N,) area-weighted O over the visible faces, NaN if none
    mask_overlap: np.ndarray  # (N,) % of the mask under nearer animals' masks, NaN if none


def _mask_overlap(scene: Scene, rows: np.ndarray, eye: np.ndarray) -> np.ndarray:
    """For the rows of one frame: the share (%) of each animal's mask covered by the
    masks of the animals nearer the camera (the paper's 2D check); NaN without a mask."""
    out = np.full(len(rows), np.nan)
    masks = {}
    for i in rows:
        if scene.rles[i] is not None:
            masks[i] = rle_io.decode({"size": [scene.height, scene.width],
                                      "counts": scene.rles[i]})
    distance = np.linalg.norm(scene.boxes.center[rows] - eye, axis=1)
    order = rows[np.argsort(distance, kind="stable")]
    nearer = np.zeros((scene.height, scene.width), dtype=bool)
    for i in order:
        if i in masks:
            area = int(masks[i].sum())
            if area:
                out[np.nonzero(rows == i)[0][0]] = 100.0 * np.count_nonzero(
                    masks[i] & nearer) / area
            nearer |= masks[i]
    return out


def score_scene(scene: Scene, settings: ViewpointSettings | None = None) -> FrameScores:
    """Visibility, quality, occlusion, effective visibility and grades of every row."""
    settings = settings or ViewpointSettings()
    quality = face_quality(scene.boxes, scene.cam2world, scene.K, scene.width, scene.height,
                           settings.quality)
    n = len(scene.frames)
    occ = np.full((n, 5), np.nan)
    occluder = np.zeros((n, 5), dtype=np.int64)
    overlap = np.full(n, np.nan)
    eyes = scene.cam2world[:, :3, 3]
    for frame in np.unique(scene.frames):
        rows = np.nonzero(scene.frames == frame)[0]
        test = np.zeros((len(rows), 6), dtype=bool)
        test[:, :5] = quality.visible[rows]
        result = face_occlusion(eyes[rows[0]], scene.boxes[rows], test, n=settings.grid)
        occ[rows] = result.pct[:, :5]
        hit = result.occluder[:, :5]
        occluder[rows] = np.where(hit >= 0, scene.track_ids[rows][np.maximum(hit, 0)], 0)
        if len(rows) > 1:
            overlap[rows] = _mask_overlap(scene, rows, eyes[rows[0]])
        else:
            overlap[rows] = np.where([scene.rles[rows[0]] is not None], 0.0, np.nan)
    e = np.where(quality.visible, quality.v * (1.0 - np.nan_to_num(occ) / 100.0), 0.0)
    grade = frame_grades(quality.q, quality.visible, occ, settings.grades)
    azimuth, elevation = body_directions(scene.boxes, eyes)
    weights = np.where(quality.visible, quality.area_px, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        occlusion_3d = np.where(weights.sum(axis=1) > 0,
                                np.sum(weights * np.nan_to_num(occ), axis=1)
                                / weights.sum(axis=1), np.nan)
    return FrameScores(quality, occ, occluder, e, grade, azimuth, elevation,
                       wildbook_viewpoint(azimuth, elevation), occlusion_3d, overlap)


def _nullable(values: np.ndarray, digits: int = 6) -> list[float | None]:
    return [None if not np.isfinite(v) else round(float(v), digits) for v in values]


def _track_event(scene: Scene, scores: FrameScores, track: int, run_id: str,
                 settings: ViewpointSettings) -> ViewpointsScored:
    rows = np.nonzero(scene.track_ids == track)[0]
    frames = scene.frames[rows]
    q = scores.quality
    summary = summarise_track(frames, q.q[rows], q.visible[rows], scores.occlusion_pct[rows],
                              scores.e[rows], settings.grades)
    faces = {}
    for f, name in enumerate(VIEW_FACES):
        faces[name] = {
            "visible": [bool(v) for v in q.visible[rows, f]],
            **{k: [round(float(x), 6) for x in getattr(q, k)[rows, f]]
               for k in ("cos_view", "v", "a", "d", "r", "q")},
            "occlusion_pct": _nullable(scores.occlusion_pct[rows, f]),
            "e": [round(float(x), 6) for x in scores.e[rows, f]],
            "grade": [str(g) for g in scores.grade[rows, f]],
            "occluder": [int(o) or None for o in scores.occluder[rows, f]],
        }
    dominant = np.where(q.visible[rows].any(axis=1), np.argmax(q.q[rows], axis=1), -1)
    views = {
        "azimuth_deg": [round(float(a), 4) for a in scores.azimuth[rows]],
        "elevation_deg": [round(float(a), 4) for a in scores.elevation[rows]],
        "wildbook": [str(w) for w in scores.wildbook[rows]],
        "dominant_face": [VIEW_FACES[d] if d >= 0 else None for d in dominant],
        "occlusion_pct": _nullable(scores.occlusion_3d[rows]),
        "mask_overlap_pct": _nullable(scores.mask_overlap[rows]),
    }
    # The track's primary occluder: the animal that blocks the most of its faces overall.
    blocked = np.nan_to_num(scores.occlusion_pct[rows])
    ids = scores.occluder[rows]
    totals = {int(k): float(blocked[ids == k].sum()) for k in np.unique(ids) if k}
    primary = max(totals, key=lambda k: (totals[k], -k)) if totals else None
    names = lambda mask: [VIEW_FACES[f] for f in range(5) if mask[f]]  # noqa: E731
    exemplars = {
        VIEW_FACES[f]: [{"frame": int(fr), "q": round(float(q.q[rows][i, f]), 6),
                         "e": round(float(scores.e[rows][i, f]), 6)}
                        for fr in summary.exemplars[f]
                        for i in [int(np.nonzero(frames == fr)[0][0])]]
        for f in range(5)}
    suggestions = []
    middle = rows[len(rows) // 2]
    for f, name in enumerate(VIEW_FACES):
        if summary.covered[f]:
            continue
        s = suggest(scene.boxes[middle:middle + 1], name,
                    elevation_deg=settings.suggest_elevation_deg,
                    cam2world=scene.cam2world[middle],
                    gimbal_yaw_deg=None if scene.gimbal_yaw is None
                    else float(scene.gimbal_yaw[middle]),
                    up_world=None if scene.up is None else scene.up[middle])
        suggestions.append({
            "face": name, "reason": "never_seen" if summary.never_seen[f] else "not_covered",
            "frame": int(scene.frames[middle]), "azimuth_deg": s.azimuth_deg,
            "elevation_deg": s.elevation_deg,
            "direction_world": [round(float(v), 6) for v in s.direction_world],
            "bearing_deg": None if s.bearing_deg is None else round(s.bearing_deg, 3),
            "elevation_world_deg": None if s.elevation_world_deg is None
            else round(s.elevation_world_deg, 3)})
    return ViewpointsScored(
        video_id=scene.video_id, run_id=run_id, track_id=int(track),
        frames=[int(f) for f in frames], faces=faces, views=views,
        summary={
            "coverage": [round(float(c), 6) for c in summary.coverage],
            "max_q": [round(float(c), 6) for c in summary.max_q],
            "mean_e": _nullable(summary.mean_e),
            "best_frame": [int(b) if b >= 0 else None for b in summary.best_frame],
            "worst_frame": [int(b) if b >= 0 else None for b in summary.worst_frame],
            "diversity": round(summary.diversity, 6), "n_covered": summary.n_covered,
            "grade": summary.grade, "covered": names(summary.covered),
            "never_seen": names(summary.never_seen),
            "consistently_occluded": names(summary.consistently_occluded),
            "mean_e_visible": _nullable(np.array([summary.mean_e_visible]))[0],
            "hard_to_photograph": summary.hard_to_photograph, "primary_occluder": primary},
        exemplars=exemplars, suggestions=suggestions)


@dataclasses.dataclass(frozen=True)
class ViewpointRun:
    video_id: str
    run_id: str
    n_tracks: int
    n_frames: int
    grades: dict[int, str]
    inbox_segment: Path | None


def compute_viewpoints(store: SessionLike, video_id: str,
                       settings: ViewpointSettings | None = None) -> ViewpointRun:
    """Score every box of the video and append the run (one `ViewpointsScored` per track
    and a `ViewpointsRan`, in one batch)."""
    settings = settings or ViewpointSettings()
    session = as_session(store)
    scene = load_scene(session, video_id)
    scores = score_scene(scene, settings)
    run_id = str(uuid7())
    events: list[DomainEvent] = [_track_event(scene, scores, int(t), run_id, settings)
                                 for t in np.unique(scene.track_ids)]
    events.append(ViewpointsRan(video_id=video_id, run_id=run_id, settings=settings.to_json(),
                                as_of_position=scene.as_of_position, n_tracks=len(events),
                                n_frames=int(len(np.unique(scene.frames)))))
    segment, _ = append_run(session, video_id, events, "viewpoints", run_id)
    grades = {e.track_id: e.summary["grade"] for e in events if isinstance(e, ViewpointsScored)}
    return ViewpointRun(video_id, run_id, len(grades), int(len(np.unique(scene.frames))),
                        grades, segment)


def settings_from_options(*, threshold: float | None = None, grid: int | None = None,
                          min_separation: int | None = None, exemplars: int | None = None,
                          area_reference: float | None = None,
                          overrides: Sequence[str] = ()) -> ViewpointSettings:
    """Settings from CLI-style options; ``overrides`` are ``grades.NAME=JSON`` pairs."""
    quality = QualitySettings(
        **{k: v for k, v in (("visible_threshold", threshold),
                             ("area_reference", area_reference)) if v is not None})
    grade_args: dict[str, Any] = {k: v for k, v in (("min_separation", min_separation),
                                                    ("exemplars", exemplars)) if v is not None}
    for item in overrides:
        name, _, value = item.partition("=")
        field = name.removeprefix("grades.")
        if not value or field not in {f.name for f in dataclasses.fields(GradeSettings)}:
            raise InputError(f"--set {item!r}: expected grades.FIELD=JSON with FIELD one of "
                             f"{', '.join(f.name for f in dataclasses.fields(GradeSettings))}")
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            raise InputError(f"--set {item!r}: {value!r} is not JSON") from None
        grade_args[field] = tuple(parsed) if isinstance(parsed, list) else parsed
    return ViewpointSettings(quality=quality, grades=GradeSettings(**grade_args),
                             **({"grid": grid} if grid is not None else {}))
