"""What every exporter reads: the effective boxes of the selected videos with their
cameras, masks, classes and occlusion, gathered from the views in one consistent read.

Exporters never see the raw log. Boxes come in their semantic axes (local x the front,
y the left, z the top, by `face_labels`), so a box's heading is its x axis whatever PCA
did. Rejected boxes are never exported.

Beside the exported boxes, each video carries the animals of its exported frames that are
not exported (`Unlabelled`): the boxes ``--where`` / ``--only-reviewed`` left out and the
detections that have no box at all. A training set that keeps a frame must say where they
are (KITTI ``DontCare``, Omni3D ignore regions), or a detector learns that they are
background. Rejected boxes, and the detections they were fitted to, are not animals: a
person said so.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from store import Store
from wildlift import reads
from wildlift.errors import ExportError, InputError, shown
from wildlift.geometry import OrientedBoxes
from wildlift.io.cut3r import Cut3rLayout
from wildlift.reads import BoxTable, FrameCamera
from wildlift.service import stale_notes
from wildlift.session import Session, SessionLike, as_session
from wildlift.views.viewpoint import VIEWPOINT_VIEWS

REVIEWED_SOURCES = ("edited", "snapped", "proportions", "copied", "propagated")
"""Box sources that mean a person set the box; with ``reviewed = 'accepted'`` these make a
box "reviewed" for ``--only-reviewed`` (interpolated boxes are not, unless accepted)."""

UNLABELLED_POLICIES = ("ignore", "skip-frame")
"""What a training export does with the animals of a kept frame that it does not export:
mark them as regions to ignore (the default), or leave such frames out."""


_NO_BOXES = OrientedBoxes(np.zeros((0, 3)), np.ones((0, 3)), np.tile([1.0, 0, 0, 0], (0, 1)))


@dataclass(frozen=True)
class Unlabelled:
    """The animals in a video's exported frames that are not exported, M rows in frame
    order: in each frame the boxes the selection left out (track order), then the
    detections without any box (untracked, dropped clusters, tracked but never fitted; by
    detection). Never rejected boxes or their detections."""

    frames: np.ndarray
    """(M,) int frame of each row."""
    classes: list[str]
    """(M) the track's class for a box, the detection's own class for a detection."""
    bbox2d: np.ndarray
    """(M, 4) x1, y1, x2, y2 of the mask (pixels, ends exclusive); NaN without a mask."""
    box_rows: np.ndarray
    """(M,) int row of the animal's box in `boxes`, -1 for a detection without a box."""
    boxes: OrientedBoxes
    """(K) the left-out boxes, semantic, in the reconstruction's world."""
    occlusion_pct: np.ndarray
    """(M,) as `VideoExport.occlusion_pct`; NaN for detections."""

    @classmethod
    def empty(cls) -> Unlabelled:
        return cls(np.zeros(0, np.int64), [], np.zeros((0, 4)), np.zeros(0, np.int64),
                   _NO_BOXES, np.zeros(0))

    def __len__(self) -> int:
        return len(self.frames)

    def rows_at(self, frame: int) -> np.ndarray:
        return np.nonzero(self.frames == frame)[0]

    def box(self, row: int) -> OrientedBoxes | None:
        """Row ``row``'s box (a length-1 `OrientedBoxes`), None for a detection."""
        k = int(self.box_rows[row])
        return None if k < 0 else self.boxes[k]


@dataclass(frozen=True)
class VideoExport:
    """One video's exported boxes, one row per frame x track (N rows, frame then track
    order), and the cameras of its sampled frames."""

    video_id: str
    path: Path
    width: int
    height: int
    fps: float
    layout: Cut3rLayout
    cameras: dict[int, FrameCamera]
    frames: np.ndarray
    """(N,) int frame of each row."""
    track_ids: np.ndarray
    """(N,) int."""
    classes: list[str]
    """(N) the track's class (species)."""
    boxes: OrientedBoxes
    """(N) semantic boxes in the reconstruction's world."""
    sources: list[str]
    """(N) the box's source in the ``boxes`` view."""
    reviewed: list[str | None]
    rles: list[str | None]
    """(N) the tracked detection's COCO RLE counts at (height, width), None if none."""
    bbox2d: np.ndarray
    """(N, 4) x1, y1, x2, y2 of the mask (pixels, ends exclusive); NaN without a mask."""
    scores: np.ndarray
    """(N,) the detection's score; NaN without one."""
    occlusion_pct: np.ndarray
    """(N,) share of the visible faces hidden by other animals (WildLIFT-V); NaN if no
    viewpoint run covers the box."""
    unlabelled: Unlabelled = field(default_factory=Unlabelled.empty)
    """The animals of the exported frames that are not exported."""
    metres_per_unit: float | None = None
    """The video's metres per reconstruction unit from its telemetry (`reads.video_scale`);
    None where it is not known."""
    scale: float = 1.0
    """What the boxes and camera positions were multiplied by (`in_metres`): 1 in
    reconstruction units, else metres per unit."""
    source_frames: dict[int, int] = field(default_factory=dict)
    """``{frame: source_frame}`` of every sampled frame (camera or not): the frame's index
    in the video file."""
    n_frames: int = 0
    """The video file's frame count (the ``videos`` view; 0 where unknown)."""

    def rows_at(self, frame: int) -> np.ndarray:
        return np.nonzero(self.frames == frame)[0]


@dataclass(frozen=True)
class ExportSet:
    videos: list[VideoExport]
    position: int
    """The log position the views reflected when they were read."""
    notes: list[str] = field(default_factory=list)
    """One line for each video whose viewpoint views (the occlusion, the face rows of
    ``where``) are older than its boxes."""

    @property
    def n_boxes(self) -> int:
        return sum(len(v.frames) for v in self.videos)


def selection_sql(where: str | None = None, only_reviewed: bool = False) -> str:
    """A SQL condition over ``boxes b``: the boxes an export with these options exports.
    Never a rejected box; with ``only_reviewed`` only reviewed ones; with ``where`` (a
    predicate over ``boxes b`` and ``face_visibility fv``) a box any of whose face rows
    matches."""
    sql = "b.reviewed IS DISTINCT FROM 'rejected'"
    if only_reviewed:
        sources = ", ".join(f"'{s}'" for s in REVIEWED_SOURCES)
        sql += f" AND (b.reviewed = 'accepted' OR b.source IN ({sources}))"
    if where is not None:
        if ";" in where:
            raise InputError("--where takes one SQL predicate, without ';'")
        sql += (" AND (b.video_id, b.track_id, b.frame) IN (SELECT DISTINCT b.video_id, "
                "b.track_id, b.frame FROM boxes b LEFT JOIN face_visibility fv ON "
                "fv.video_id = b.video_id AND fv.track_id = b.track_id AND fv.frame = b.frame "
                f"WHERE {where})")
    return sql


def unlabelled_policy(value: str) -> str:
    """``value`` if it is one of `UNLABELLED_POLICIES`, else an `InputError` (one line; the
    export has written nothing yet)."""
    if value not in UNLABELLED_POLICIES:
        raise InputError(f"--unlabelled {shown(value)}: expected one of "
                         f"{', '.join(UNLABELLED_POLICIES)}")
    return value


def known_videos(opened: Store, wanted: Sequence[str] = ()) -> list[str]:
    """The store's video ids, sorted; an `InputError` names any of ``wanted`` it lacks."""
    known = [r["video_id"] for r in opened.query(
        "SELECT video_id FROM videos ORDER BY video_id").to_pylist()]
    missing = sorted(set(wanted) - set(known))
    if missing:
        raise InputError(f"videos not in the store: {', '.join(missing)}")
    return known


def load_export(store: SessionLike, video_ids: Sequence[str] = (), *, where: str | None = None,
                only_reviewed: bool = False) -> ExportSet:
    """The boxes to export: every video (or ``video_ids``), boxes matching ``where`` (a SQL
    predicate over ``boxes b`` and ``face_visibility fv``: a box is kept when any of its
    face rows matches), reviewed ones only if asked; and the animals of their frames that
    are not exported (`VideoExport.unlabelled`). Read at one log position."""
    selected = selection_sql(where, only_reviewed)
    session = as_session(store)
    out = []
    with session.reading() as opened:
        known = known_videos(opened, video_ids)
        for video_id in video_ids or known:
            out.append(_video(session, video_id, selected))
        position = opened.head_position()
        notes = stale_notes(opened, session.path, VIEWPOINT_VIEWS, video_ids)
    return ExportSet([v for v in out if v is not None], position, notes)


def _video(session: Session, video_id: str, selected: str) -> VideoExport | None:
    """One video's export; None when it has no reconstruction (nothing to place a box in)."""
    record = reads.video(session, video_id, need_file=False)
    _, layout, cameras = reads.cameras(session, video_id, record.width, record.height)
    if layout is None:
        return None
    # Every box that is not rejected, marked whether the selection keeps it: the others in
    # an exported frame are animals the export must not call background. Boxes on frames
    # without a camera cannot be placed in an image and are left out.
    table = reads.box_table(session, video_id, select=selected, occlusion=True)
    table = table[table.has_camera]
    chosen = table[table.selected]
    kept = set(chosen.frames.tolist())
    left_out = table[~table.selected & np.isin(table.frames, list(kept))]
    # A detection has a box when a box (rejected ones too) was fitted to it, as box_table
    # finds it.
    unboxed = [d for d in session.rows("""
        SELECT d.frame, d.class, d.x1, d.y1, d.x2, d.y2 FROM detections d
        WHERE d.video_id = ? AND NOT (d.dropped IS NULL AND EXISTS (SELECT 1 FROM boxes b
            WHERE b.video_id = d.video_id AND b.frame = d.frame
            AND b.det_track_id = d.track_id))
        ORDER BY d.frame, d.det_id""", [video_id]) if d["frame"] in kept]
    species = reads.track_classes(session, video_id)
    return VideoExport(
        video_id=video_id, path=record.path, width=record.width, height=record.height,
        fps=record.fps, layout=layout, cameras=cameras, frames=chosen.frames,
        track_ids=chosen.track_ids,
        classes=[species.get(int(t), "animal") for t in chosen.track_ids],
        boxes=chosen.semantic(), sources=chosen.sources, reviewed=chosen.reviewed,
        rles=chosen.rles, bbox2d=chosen.bbox2d, scores=chosen.scores,
        occlusion_pct=chosen.occlusion_pct, unlabelled=_unlabelled(left_out, unboxed, species),
        metres_per_unit=reads.video_scale(session, video_id),
        source_frames={f.frame: f.source_frame for f in record.frames},
        n_frames=record.n_frames)


def _unlabelled(left_out: BoxTable, unboxed: list[dict[str, Any]],
                species: dict[int, str]) -> Unlabelled:
    frames = np.concatenate([left_out.frames, np.array([d["frame"] for d in unboxed],
                                                       dtype=np.int64)])
    # Stable on the frame: each frame's boxes (track order), then its detections.
    order = np.argsort(frames, kind="stable")
    bbox2d = np.vstack([left_out.bbox2d,
                        np.array([[d["x1"], d["y1"], d["x2"], d["y2"]] for d in unboxed],
                                 dtype=float).reshape(len(unboxed), 4)])
    box_rows = np.concatenate([np.arange(len(left_out)),
                               np.full(len(unboxed), -1)]).astype(np.int64)
    classes = ([species.get(int(t), "animal") for t in left_out.track_ids]
               + [d["class"] for d in unboxed])
    occlusion = np.concatenate([left_out.occlusion_pct, np.full(len(unboxed), np.nan)])
    return Unlabelled(frames[order], [classes[i] for i in order], bbox2d[order],
                      box_rows[order], left_out.semantic(), occlusion[order])


def metres_per_unit(export: ExportSet, reference: str | None) -> dict[str, float]:
    """Metres per reconstruction unit of each video: from ``reference`` "SPECIES=METRES"
    (the species' typical body length), the median length of that class's boxes in the
    video maps to it, and each reconstruction having its own scale, a video without a box
    of that class gets none; without a reference, the scale its telemetry gave
    (`VideoExport.metres_per_unit`), for the videos that have one."""
    if reference is None:
        return {v.video_id: v.metres_per_unit for v in export.videos
                if v.metres_per_unit is not None}
    name, _, value = reference.partition("=")
    try:
        metres = float(value)
    except ValueError:
        raise InputError(f"--reference {reference!r}: expected SPECIES=METRES, e.g. "
                         "zebra=2.5") from None
    if metres <= 0:
        raise InputError(f"--reference {reference!r}: the length must be positive")
    scales = {}
    for v in export.videos:
        lengths = [v.boxes.dims[i, 0] for i, c in enumerate(v.classes) if c == name]
        if lengths:
            scales[v.video_id] = metres / float(np.median(lengths))
    if not scales:
        raise InputError(f"--reference {reference!r}: no exported box of class {name!r}")
    return scales


UNITS = ("auto", "metres", "reconstruction")
"""A training export's lengths: ``auto`` is metres when every exported video has a scale
from its telemetry, else reconstruction units for all (one dataset, one unit)."""


def units_policy(units: str) -> str:
    """``units`` when it is one of `UNITS`, else an `InputError` (checked before any read)."""
    if units not in UNITS:
        raise InputError(f"--units {units!r}: expected one of {', '.join(UNITS)}")
    return units


def _scaled_boxes(boxes: OrientedBoxes, factor: float) -> OrientedBoxes:
    return OrientedBoxes(boxes.center * factor, boxes.dims * factor, boxes.quat_wxyz)


def in_metres(export: ExportSet, units: str) -> tuple[ExportSet, str]:
    """``export`` in the lengths ``units`` asks for (`UNITS`), and the unit it is in:
    "metres" (every box and camera position times its video's telemetry scale) or
    "reconstruction units". ``metres`` for a video without a scale is an `InputError`
    naming it."""
    units_policy(units)
    missing = [v.video_id for v in export.videos if v.metres_per_unit is None]
    if units == "metres" and missing:
        raise InputError(f"--units metres: no scale from the telemetry for "
                         f"{', '.join(missing)} (ingest with the SRT and fit again, or use "
                         "--units reconstruction); nothing was written")
    if units == "reconstruction" or missing:
        return export, "reconstruction units"
    videos = []
    for v in export.videos:
        f = float(v.metres_per_unit)  # type: ignore[arg-type]  # none is missing
        cameras = {}
        for frame, cam in v.cameras.items():
            cam2world = np.array(cam.cam2world, dtype=float)
            cam2world[:3, 3] *= f
            cameras[frame] = replace(cam, cam2world=cam2world)
        videos.append(replace(v, boxes=_scaled_boxes(v.boxes, f), cameras=cameras,
                              unlabelled=replace(v.unlabelled, boxes=_scaled_boxes(
                                  v.unlabelled.boxes, f)), scale=f))
    return replace(export, videos=videos), "metres"


# Corner i's sign on local axis k is bit k of i (as in OrientedBoxes.corners); an edge
# joins two corners that differ in one bit.
_EDGES = [(i, i | 1 << k) for i in range(8) for k in range(3) if not i >> k & 1]


def image_extent(corners_cam: np.ndarray, K: np.ndarray
                 ) -> tuple[float, float, float, float] | None:
    """The 2D box (x1, y1, x2, y2, K's pixel coordinates, unclipped) of a box given by its
    camera-frame corners (8, 3), the part behind a near plane cut away (its image would be
    unbounded); None when the whole box is behind it."""
    corners_cam = np.asarray(corners_cam, dtype=float)
    K = np.asarray(K, dtype=float)
    near = max(1e-6, 1e-3 * float(np.abs(corners_cam[:, 2]).max()))
    points = [c for c in corners_cam if c[2] >= near]
    for i, j in _EDGES:
        a, b = corners_cam[i], corners_cam[j]
        if (a[2] - near) * (b[2] - near) < 0:
            points.append(a + (near - a[2]) / (b[2] - a[2]) * (b - a))
    if not points:
        return None
    p = np.asarray(points)
    uv = (p[:, :2] / p[:, 2:3]) @ K[:2, :2].T + K[:2, 2]
    return (float(uv[:, 0].min()), float(uv[:, 1].min()), float(uv[:, 0].max()),
            float(uv[:, 1].max()))


@dataclass(frozen=True)
class ExportResult:
    """What an exporter wrote: every file under ``out_dir`` (sorted), the boxes and videos
    it covered and the bytes on disk; for a training export, the regions it marked to
    ignore and the frames it left out for animals it does not export."""

    out_dir: Path
    files: list[Path]
    n_boxes: int
    n_videos: int
    n_ignored: int = 0
    """Ignore regions written (KITTI DontCare lines, Omni3D ignore annotations)."""
    n_skipped_frames: int = 0
    """Frames left out because they hold an animal that is not exported (skip-frame)."""

    @property
    def n_bytes(self) -> int:
        return sum(f.stat().st_size for f in self.files)

    @classmethod
    def of(cls, out_dir: Path, n_boxes: int, n_videos: int, n_ignored: int = 0,
           n_skipped_frames: int = 0) -> ExportResult:
        out_dir = Path(out_dir)
        return cls(out_dir, sorted(p for p in out_dir.rglob("*") if p.is_file()), n_boxes,
                   n_videos, n_ignored, n_skipped_frames)


def inside(out_dir: Path, relative: str) -> Path:
    """``out_dir / relative``, refused when it would resolve outside ``out_dir``: names
    that come from the data (video ids) must never steer a write elsewhere."""
    root = Path(out_dir).resolve()
    path = (root / relative).resolve()
    if not path.is_relative_to(root) or path == root:
        raise ExportError(f"{relative!r} would be written outside the export folder {out_dir}")
    return path


def prepare_out_dir(out_dir: Path) -> Path:
    """``out_dir``, created; an existing non-empty folder is refused (an export never
    mixes with older files)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise InputError(f"{out_dir}: exists and is not an empty folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    return out_dir
