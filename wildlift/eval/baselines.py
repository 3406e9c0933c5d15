"""Baseline trackers fed exactly the detections WildLIFT-RT was fed.

- 2D: ByteTrack, OC-SORT and BoT-SORT from Roboflow's ``trackers`` (Apache-2.0,
  clean-room re-implementations, no ReID, no weights), on each detection's mask box,
  score and class. Each runs twice: with its own defaults (``lost_track_buffer`` scaled
  by the video's frame rate, as the package intends) and with WildLIFT's birth and
  re-identification policy (``matched``): a track is born from any single detection and
  lives as many frames unmatched as WildLIFT bridges (``lifetime``: the stitching's
  ``max_gap`` where it ran, else ``k_miss + k_dormant``), the thresholds that would
  discard a detection set to 0. Their association thresholds stay their own.
- 3D: nearest-neighbour association of the lifted centroids without a Kalman filter
  (the paper's "CUT3R (3D)" ablation): Hungarian assignment on the distance to each
  track's last centroid, same class, within WildLIFT's gate; a track unmatched for
  ``lifetime`` frames ends.

The package outputs the detection boxes themselves, so every method is scored on the
same boxes; only the identities differ. ``trackers`` is installed without its
dependencies (it asks for the GUI build of OpenCV): ``pip install --no-deps
trackers==2.6.1`` and the ``eval`` extra.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from wildlift.errors import InputError
from wildlift.rt.track import TrackerConfig

TRACKERS_2D = ("bytetrack", "ocsort", "botsort")
SETTINGS = ("default", "matched")
_INVALID = 1e6  # a pair beyond the gate, dropped after solving


@dataclass(frozen=True)
class VideoDetections:
    """One video's detections, in (frame, det_id) order, N rows.

    Frames run 0..n_frames-1; a frame without a detection still exists (trackers age).
    """

    n_frames: int
    fps: float
    frame: np.ndarray
    """(N,) int, the store's frame index."""
    det_id: np.ndarray
    """(N,) int, unique within a frame."""
    label: np.ndarray
    """(N,) str, the class the segmentation gave (the species prompt it matched)."""
    score: np.ndarray
    """(N,) float in [0, 1]."""
    xyxy: np.ndarray
    """(N, 4) float, the mask's box in pixels."""
    centroid: np.ndarray
    """(N, 3) float, the lifted cluster's centroid (reconstruction frame); NaN where the
    lift dropped the detection."""
    track_id: np.ndarray
    """(N,) int, WildLIFT-RT's track (-1 where it gave none)."""

    def __post_init__(self) -> None:
        n = len(self.frame)
        shapes = {"det_id": (n,), "label": (n,), "score": (n,), "xyxy": (n, 4),
                  "centroid": (n, 3), "track_id": (n,)}
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise InputError(f"VideoDetections.{name} must have shape {shape}, got "
                                 f"{np.shape(getattr(self, name))}")
        if n and (self.frame.min() < 0 or self.frame.max() >= self.n_frames):
            raise InputError(f"detection frames must lie in 0..{self.n_frames - 1}")

    @property
    def lifted(self) -> np.ndarray:
        """(N,) bool: the detection has a 3D centroid."""
        return np.isfinite(self.centroid).all(axis=1)

    def rows(self, ids: np.ndarray) -> list[tuple[int, int, float, float, float, float]]:
        """MOTChallenge-style rows (frame, id, x1, y1, x2, y2) of the detections with an
        id (``ids`` (N,), -1 = none)."""
        keep = np.nonzero(ids >= 0)[0]
        return [(int(self.frame[i]), int(ids[i]), *map(float, self.xyxy[i])) for i in keep]


def load_detections(store_path: Path, video_id: str) -> VideoDetections:
    """The video's detections and WildLIFT-RT's tracks from the store's views."""
    from wildlift.session import as_session

    with as_session(store_path).reading() as opened:
        t = opened.query(
            "SELECT frame, det_id, class, score, x1, y1, x2, y2, centroid_x, centroid_y, "
            "centroid_z, dropped, track_id FROM detections WHERE video_id = ? "
            "ORDER BY frame, det_id", [video_id]).to_pydict()
        frames = opened.query("SELECT count(*) AS n FROM frames WHERE video_id = ?",
                              [video_id]).to_pylist()[0]["n"]
        video = opened.query("SELECT fps FROM videos WHERE video_id = ?",
                             [video_id]).to_pylist()
    if not video:
        raise InputError(f"video {video_id!r} is not in the store")
    if not t["frame"]:
        raise InputError(f"video {video_id!r} has no detections; run `wildlift segment`")
    centroid = np.array([[np.nan] * 3 if d is not None or x is None else [x, y, z]
                         for x, y, z, d in zip(t["centroid_x"], t["centroid_y"],
                                               t["centroid_z"], t["dropped"], strict=True)],
                        dtype=float)
    return VideoDetections(
        n_frames=int(frames), fps=float(video[0]["fps"] or 30.0),
        frame=np.array(t["frame"], dtype=int), det_id=np.array(t["det_id"], dtype=int),
        label=np.array([c or "" for c in t["class"]], dtype=str),
        score=np.array([1.0 if s is None else s for s in t["score"]], dtype=float),
        xyxy=np.column_stack([t[k] for k in ("x1", "y1", "x2", "y2")]).astype(float),
        centroid=centroid,
        track_id=np.array([-1 if k is None else k for k in t["track_id"]], dtype=int))


def settings_for(name: str, setting: str, *, fps: float,
                 config: TrackerConfig | None = None, lifetime: int | None = None
                 ) -> dict[str, Any]:
    """The constructor arguments of a 2D baseline: its defaults (only the frame rate
    given) or matched to WildLIFT's policy (see the module; ``lifetime`` default
    ``k_miss + k_dormant``)."""
    config = config or TrackerConfig()
    if name not in TRACKERS_2D:
        raise InputError(f"unknown baseline {name!r}; choose from {', '.join(TRACKERS_2D)}")
    if setting == "default":
        return {"frame_rate": fps}
    if setting != "matched":
        raise InputError(f"baseline settings must be one of {SETTINGS}, got {setting!r}")
    # frame_rate 30 makes lost_track_buffer a count of frames (the package scales it by
    # frame_rate / 30).
    matched: dict[str, Any] = {"frame_rate": 30.0,
                               "lost_track_buffer": lifetime or config.k_miss + config.k_dormant,
                               "minimum_consecutive_frames": 1}
    if name in ("bytetrack", "botsort"):
        matched["track_activation_threshold"] = 0.0
    if name == "ocsort":
        # OC-SORT drops detections under this threshold altogether; WildLIFT uses all.
        matched["high_conf_det_threshold"] = 0.0
    return matched


def _tracker(name: str, kwargs: Mapping[str, Any]):  # noqa: ANN202 (a trackers object)
    try:
        import trackers
    except ImportError:
        raise InputError("the 2D baselines need Roboflow's trackers: pip install --no-deps "
                         "trackers==2.6.1 and pip install 'wildlift[eval]'") from None
    cls = {"bytetrack": trackers.ByteTrackTracker, "ocsort": trackers.OCSORTTracker,
           "botsort": trackers.BoTSORTTracker}[name]
    return cls(**kwargs)


def run_2d(detections: VideoDetections, name: str, kwargs: Mapping[str, Any], *,
           images: Callable[[int], np.ndarray] | None = None) -> np.ndarray:
    """Run a ``trackers`` baseline over every frame; returns the id it gave each
    detection (N,), -1 where it reported none (unconfirmed or suppressed). ``images``
    gives frame f as (H, W, 3) BGR uint8, for BoT-SORT's camera-motion compensation."""
    import supervision as sv

    tracker = _tracker(name, kwargs)
    needs_images = name == "botsort" and kwargs.get("enable_cmc", True)
    if needs_images and images is None:
        raise InputError("BoT-SORT with camera-motion compensation needs the frames")
    ids = np.full(len(detections.frame), -1, dtype=int)
    classes = {c: i for i, c in enumerate(sorted(set(detections.label.tolist())))}
    bounds = np.searchsorted(detections.frame, np.arange(detections.n_frames + 1))
    for f in range(detections.n_frames):
        rows = np.arange(bounds[f], bounds[f + 1])
        if len(rows):
            dets = sv.Detections(
                xyxy=detections.xyxy[rows].astype(np.float32),
                confidence=detections.score[rows].astype(np.float32),
                class_id=np.array([classes[c] for c in detections.label[rows]], dtype=int),
                data={"row": rows})
        else:
            dets = sv.Detections.empty()
            dets.data["row"] = np.zeros(0, dtype=int)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "frame ignored" from the trackers without CMC
            out = tracker.update(dets, frame=images(f) if needs_images else None)
        if len(out):
            ids[np.asarray(out.data["row"], dtype=int)] = np.asarray(out.tracker_id, dtype=int)
    return ids


def nearest_neighbour_3d(detections: VideoDetections, *, gate: float, lifetime: int
                         ) -> np.ndarray:
    """The no-Kalman 3D ablation: each lifted detection joins the same-class track whose
    last centroid is nearest (Hungarian, within ``gate`` reconstruction units), else
    starts one; a track unmatched for ``lifetime`` frames ends. Returns the id per
    detection (N,), -1 for detections the lift dropped."""
    if gate <= 0 or lifetime < 1:
        raise InputError(f"gate must be > 0 and lifetime >= 1, got {gate}, {lifetime}")
    ids = np.full(len(detections.frame), -1, dtype=int)
    last: dict[int, tuple[np.ndarray, str, int]] = {}  # id -> (centroid, class, frame)
    next_id = 0
    lifted = detections.lifted
    bounds = np.searchsorted(detections.frame, np.arange(detections.n_frames + 1))
    for f in range(detections.n_frames):
        rows = [i for i in range(bounds[f], bounds[f + 1]) if lifted[i]]
        live = [k for k, (_, _, seen) in last.items() if f - seen <= lifetime]
        last = {k: last[k] for k in live}
        if rows and live:
            cost = np.full((len(rows), len(live)), _INVALID)
            for a, i in enumerate(rows):
                for b, k in enumerate(live):
                    c, label, _ = last[k]
                    d = float(np.linalg.norm(detections.centroid[i] - c))
                    if label == detections.label[i] and d <= gate:
                        cost[a, b] = d
            for a, b in zip(*linear_sum_assignment(cost), strict=True):
                if cost[a, b] < _INVALID:
                    ids[rows[a]] = live[b]
        for i in rows:
            if ids[i] < 0:
                ids[i] = next_id
                next_id += 1
            last[int(ids[i])] = (detections.centroid[i], str(detections.label[i]), f)
    return ids
