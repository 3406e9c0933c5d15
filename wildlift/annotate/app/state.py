"""What the box tool keeps between redraws: the view it read, each frame's cloud, the
scene nodes of a box, a client's own edits, and the video reader."""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path
from typing import Any

import cv2
import numpy as np


@dataclasses.dataclass(frozen=True)
class BoxRow:
    """One row of the ``boxes`` view with the frame's face labels; centre in world units."""

    frame: int
    track_id: int
    center: np.ndarray  # (3,) world
    dims: np.ndarray  # (3,) l, w, h
    quat: np.ndarray  # (4,) wxyz, box-local to world
    source: str
    keyframe: str
    reviewed: str | None
    front: str
    top: str
    left: str
    confidence: float | None = None
    """The fit's confidence in an automatic box (``boxes.confidence``); None otherwise."""


@dataclasses.dataclass(frozen=True)
class ViewState:
    """The video's boxes, labels and track versions at one head position of the log."""

    head: int
    rows: tuple[BoxRow, ...]
    by_frame: dict[int, tuple[BoxRow, ...]]
    by_track: dict[int, dict[int, BoxRow]]
    versions: dict[int, int]
    """Each track stream's version (0: never edited)."""
    classes: dict[int, str]

    @property
    def tracks(self) -> tuple[int, ...]:
        return tuple(sorted(self.by_track))

    def box(self, track: int | None, frame: int) -> BoxRow | None:
        if track is None:
            return None
        return self.by_track.get(track, {}).get(frame)


@dataclasses.dataclass(frozen=True)
class FrameData:
    """What a frame switch sends, computed once per frame (the LRU cache's values)."""

    frame: int
    points: np.ndarray  # (N, 3) float32, world minus `AnnotationApp.origin`
    colors: np.ndarray  # (N, 3) uint8 from the video frame
    pixels: np.ndarray  # (N,) int32 flat model pixel of each point
    video_pixels: np.ndarray  # (N,) int32 flat video pixel of each point
    point_size: float
    cam2world: np.ndarray  # (4, 4)
    fov: float  # vertical, radians
    aspect: float
    image: np.ndarray | None  # (h, w, 3) uint8, small, for the frustum
    depth_scale: float  # median depth, to size the frustum


@dataclasses.dataclass(frozen=True)
class BoxNodes:
    """The scene handles of one drawn box."""

    frame: Any  # the box's frame node (position, wxyz); the others are its children
    edges: Any
    fill: Any
    label: Any
    text: str


@dataclasses.dataclass(frozen=True)
class OwnEdit:
    """An edit this session made: the stream versions before and after it."""

    what: str
    track_id: int
    frame: int
    stream_id: str
    version_before: int
    version_after: int


class VideoReader:
    """Decodes sampled frames on demand: forward reads when close ahead, else a seek."""

    def __init__(self, path: Path) -> None:
        self._path = path
        self._capture: cv2.VideoCapture | None = None
        self._next = 0
        self._lock = threading.Lock()

    def read(self, source_frame: int) -> np.ndarray | None:
        with self._lock:
            if self._capture is None:
                self._capture = cv2.VideoCapture(str(self._path))
                self._next = 0
                if not self._capture.isOpened():
                    return None
            capture = self._capture
            if source_frame < self._next or source_frame - self._next > 64:
                capture.set(cv2.CAP_PROP_POS_FRAMES, source_frame)
                self._next = source_frame
            while self._next < source_frame:
                if not capture.grab():
                    return None
                self._next += 1
            ok, bgr = capture.read()
            self._next += 1
            return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if ok else None

    def close(self) -> None:
        with self._lock:
            if self._capture is not None:
                self._capture.release()
                self._capture = None
