"""Metres in a reconstruction: the telemetry's altitude over the camera's height above the
ground (docs/fitting.md §7).

A feed-forward reconstruction has no units. A DJI log's ``rel_alt`` is the drone's height
in metres above its take-off point; over flat ground that is its height above the ground
the animals stand on. The same height in reconstruction units is the camera centre's
height above the ground plane along the gimbal's up. Their ratio, per frame, is metres per
unit; its median over the video is the video's scale and the spread says how far to trust
it (terrain that is not flat, a take-off point above or below the animals, the
reconstruction's own per-frame scale error).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from wildlift.geometry.checks import as_array, unit
from wildlift.io import rle as rle_io
from wildlift.rt.types import Reconstruction

MIN_FRAMES = 5
"""Fewer frames with both heights than this give no scale."""
MIN_ALTITUDE_M = 2.0
"""A drone lower than this over its take-off point (on the ground, taking off) says
nothing of the scale."""


@dataclass(frozen=True)
class MetricScale:
    """A video's metres per reconstruction unit."""

    metres_per_unit: float
    spread: float
    """Relative spread over the frames (1.4826 x the median absolute deviation over the
    median): 0.05 means the frames agree to about 5 %."""
    n_frames: int
    per_frame: dict[int, float] = dataclasses.field(default_factory=dict)
    """Each measured frame's own ratio. A feed-forward reconstruction's scale wanders from
    frame to frame; what one frame places (the map, docs/architecture.md §6.10) is in that
    frame's units."""

    def to_dict(self) -> dict[str, Any]:
        return {"metres_per_unit": self.metres_per_unit, "spread": self.spread,
                "n_frames": self.n_frames,
                "per_frame": [{"frame": f, "metres_per_unit": r}
                              for f, r in sorted(self.per_frame.items())]}


def ground_height(points_world: np.ndarray, up_world: np.ndarray) -> float:
    """The ground's height along ``up_world (3,)`` under ``points_world (N, 3)``, the
    points of a frame that no animal covers: their median height (trees and bushes
    stand on a ground that is most of a drone's view)."""
    points = as_array(points_world, "points_world", (None, 3))
    up = unit(as_array(up_world, "up_world", (3,)), "up_world")
    if len(points) == 0:
        raise ValueError("no ground points")
    return float(np.median(points @ up))


def camera_height(recon: Reconstruction, masks: Sequence[Mapping[str, Any]],
                  up_world: np.ndarray, *, stride: int = 4) -> float | None:
    """The camera centre's height above the ground in reconstruction units, from every
    ``stride``-th model pixel that no mask (COCO RLE dicts at the video's size) covers;
    None when no such pixel has a depth."""
    layout = recon.layout
    covered = np.zeros((layout.height, layout.width), dtype=bool)
    for m in masks:
        covered |= rle_io.decode(m)
    points = recon.points_world()[::stride, ::stride]
    h, w = recon.depth.shape
    # The video pixel each sampled model pixel shows.
    grid = np.stack(np.meshgrid(np.arange(0, w, stride), np.arange(0, h, stride)), axis=-1)
    uv = np.rint(layout.model_to_original(grid.reshape(-1, 2))).astype(int)
    inside = ((uv[:, 0] >= 0) & (uv[:, 0] < layout.width) & (uv[:, 1] >= 0)
              & (uv[:, 1] < layout.height))
    free = inside.copy()
    free[inside] = ~covered[uv[inside, 1], uv[inside, 0]]
    points = points.reshape(-1, 3)[free]
    points = points[np.isfinite(points).all(axis=1)]
    if len(points) == 0:
        return None
    up = unit(as_array(up_world, "up_world", (3,)), "up_world")
    return float(recon.cam2world[:3, 3] @ up - ground_height(points, up))


def metric_scale(height_units: Mapping[int, float], rel_alt_m: Mapping[int, float | None]
                 ) -> MetricScale | None:
    """The video's scale from each frame's camera height in units and the telemetry's
    altitude in metres (frames missing either, below `MIN_ALTITUDE_M` or with the camera
    at or under the ground are left out); None from fewer than `MIN_FRAMES` frames."""
    ratios = {}
    for frame, units in height_units.items():
        metres = rel_alt_m.get(frame)
        if metres is None or not np.isfinite(metres) or metres < MIN_ALTITUDE_M:
            continue
        if units is None or not units > 0:
            continue
        ratios[int(frame)] = float(metres / units)
    if len(ratios) < MIN_FRAMES:
        return None
    r = np.array(list(ratios.values()))
    median = float(np.median(r))
    spread = float(1.4826 * np.median(np.abs(r - median)) / median)
    return MetricScale(median, spread, len(r), ratios)
