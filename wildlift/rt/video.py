"""Reading videos: identity, format, which frames to sample, and the frames themselves."""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from wildlift.errors import InputError
from wildlift.rt.types import VideoFrame

_VIDEO_ID = re.compile(r"[^A-Za-z0-9_.-]+")


@dataclass(frozen=True)
class VideoInfo:
    """What a video file is: ``fps``, ``n_frames`` (counted by decoding, not trusted from
    the container), ``width`` x ``height`` pixels, ``duration_s``."""

    path: Path
    sha256: str
    fps: float
    n_frames: int
    width: int
    height: int

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps


@dataclass(frozen=True)
class SampledFrame:
    frame: int
    source_frame: int
    t: float


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def probe(path: Path) -> VideoInfo:
    """Open ``path`` and count its frames; an unreadable file is an `InputError`."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such video file")
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise InputError(f"{path}: OpenCV cannot open this file as a video")
        fps = float(capture.get(cv2.CAP_PROP_FPS))
        width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        listed = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        n = 0
        # The container's frame count is an estimate for many codecs: count by grabbing.
        while capture.grab():
            n += 1
    finally:
        capture.release()
    if n == 0 or width <= 0 or height <= 0:
        raise InputError(f"{path}: the video has no decodable frames")
    if listed > 0 and n < 0.9 * listed - 1:
        # Far fewer than the container lists: damaged data, not an estimate off by a few.
        raise InputError(f"{path}: only {n} of the {listed} frames it lists decode; frame {n} "
                         "is damaged or the file is cut short")
    if not np.isfinite(fps) or fps <= 0:
        raise InputError(f"{path}: the video does not say its frame rate")
    return VideoInfo(path.resolve(), sha256_of(path), fps, n, width, height)


def sample(info: VideoInfo, sample_fps: float | None) -> list[SampledFrame]:
    """Frames at ``sample_fps`` (every frame when None or above the video's rate): the
    source frame nearest each multiple of 1 / sample_fps."""
    if sample_fps is not None and sample_fps <= 0:
        raise InputError(f"--fps must be positive, got {sample_fps}")
    if sample_fps is None or sample_fps >= info.fps:
        sources = np.arange(info.n_frames)
    else:
        times = np.arange(0.0, info.duration_s, 1.0 / sample_fps)
        sources = np.unique(np.minimum(np.rint(times * info.fps).astype(int), info.n_frames - 1))
    return [SampledFrame(i, int(s), float(s / info.fps)) for i, s in enumerate(sources)]


def default_video_id(path: Path) -> str:
    """A video id from the file name: its stem with anything outside [A-Za-z0-9_.-] as '-'."""
    stem = _VIDEO_ID.sub("-", Path(path).stem).strip("-.") or "video"
    return stem if stem[0].isalnum() else f"v{stem}"


def read_frames(path: Path, frames: Sequence[SampledFrame]) -> Iterator[VideoFrame]:
    """Decode the sampled frames in order (RGB); a frame that cannot be decoded is an
    `InputError` naming it."""
    wanted = sorted(frames, key=lambda f: f.source_frame)
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise InputError(f"{path}: OpenCV cannot open this file as a video")
    try:
        position = 0
        for f in wanted:
            while position < f.source_frame:
                if not capture.grab():
                    raise InputError(f"{path}: frame {position} cannot be decoded")
                position += 1
            ok, bgr = capture.read()
            position += 1
            if not ok:
                raise InputError(f"{path}: frame {f.source_frame} cannot be decoded")
            yield VideoFrame(f.frame, f.source_frame, f.t, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    finally:
        capture.release()
