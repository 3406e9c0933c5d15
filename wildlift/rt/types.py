"""The values that flow between RT stages and the interfaces every backend implements.

Frame numbers are the ingest's sampled frames, from 0; ``source_frame`` is the frame's
index in the video file and ``t`` its time in seconds from the video's start.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from wildlift.io.cut3r import Cut3rLayout
from wildlift.io.gsam2 import Detection


@dataclass(frozen=True)
class VideoFrame:
    """One sampled frame: ``rgb (H, W, 3)`` uint8 at the video's resolution."""

    frame: int
    source_frame: int
    t: float
    rgb: np.ndarray


@dataclass(frozen=True)
class Reconstruction:
    """One frame of a reconstruction, at the model's resolution (H', W').

    ``depth (H', W')`` camera z in reconstruction units; ``conf (H', W')`` >= 1;
    ``cam2world (4, 4)`` OpenCV camera to the reconstruction's world; ``K (3, 3)`` at
    model resolution; ``layout`` maps model pixels to the video's pixels.
    """

    frame: int
    depth: np.ndarray
    conf: np.ndarray
    cam2world: np.ndarray
    K: np.ndarray
    layout: Cut3rLayout

    def points_world(self) -> np.ndarray:
        """The pointmap (H', W', 3): every pixel's depth unprojected into the world."""
        h, w = self.depth.shape
        x = (np.arange(w) - self.K[0, 2]) / self.K[0, 0]
        y = (np.arange(h) - self.K[1, 2]) / self.K[1, 1]
        R, t = self.cam2world[:3, :3], self.cam2world[:3, 3]
        out = np.empty((h, w, 3))
        # world_k = depth (R_k0 x + R_k1 y + R_k2) + t_k, one coordinate at a time: a
        # tenth of the time of a (H', W', 3) x (3, 3) product.
        for k in range(3):
            out[..., k] = self.depth * (R[k, 0] * x[None, :] + (R[k, 1] * y + R[k, 2])[:, None])
            out[..., k] += t[k]
        return out


@dataclass(frozen=True)
class FrameDetections:
    """The instance masks found in one frame (masks at the video's resolution)."""

    frame: int
    detections: tuple[Detection, ...]


class ReconstructionBackend(Protocol):
    """Frames in, per-frame reconstructions out, in frame order."""

    name: str

    def reconstruct(self, frames: Iterable[VideoFrame]) -> Iterator[Reconstruction]: ...

    def describe(self) -> dict[str, Any]:
        """JSON-ready settings recorded with the run's events."""
        ...


class SegmentationBackend(Protocol):
    """Frames and a text prompt (class names) in, instance masks out, in frame order."""

    name: str

    def segment(self, frames: Iterable[VideoFrame], prompt: Sequence[str]
                ) -> Iterator[FrameDetections]: ...

    def describe(self) -> dict[str, Any]:
        """JSON-ready settings recorded with the run's events."""
        ...
