"""Mask lifting: each 2D instance mask's 3D point cluster in the reconstruction's world.

The cluster of mask M is the pointmap's points whose model pixel maps into M (the paper's
Q = {p in P_t : pi(p) in M}, with the pixel correspondence of `Cut3rLayout`). Flying
pixels at the animal's silhouette then fall to the paper's statistical filter: a point is
kept when its distance to the cluster's centroid lies within [Q1 - k IQR, Q3 + k IQR],
and the centroid is recomputed from the kept points.

The model-to-video pixel map is separable (a model row's pixels share one video row, a
column's one video column), so each mask is sampled only on the model pixels under its
bounding box, an RLE being expanded only over the columns it spans: the work per mask
is proportional to the mask's box, not to the frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from wildlift.errors import InputError
from wildlift.io import rle
from wildlift.io.cut3r import Cut3rLayout
from wildlift.rt.types import Reconstruction


@dataclass(frozen=True)
class LiftConfig:
    """Settings of the lifting.

    ``iqr_factor`` is k of the IQR filter (the paper's 1.5); a cluster with fewer than
    ``min_points`` points under its mask or after the filter is dropped (a prior
    implementation used 5, the least a box fit is worth); pixels whose confidence is
    below ``min_confidence`` are ignored (CUT3R's confidence is >= 1, so 1.0 keeps all;
    its demo shows points from 1.5, which drops the smeared band at depth edges but, on
    the simulator's small animals, too much of each mask to fit: docs/emulation.md).
    ``depth_median`` (odd, 0 = off) replaces each pixel's depth by the median over the
    mask's pixels in that window around it before the points are made: per-pixel depth
    noise and flying pixels lie along the viewing ray, where they stretch a box far more
    than the animal's own depth relief, and the median keeps that relief and the
    silhouette (it never mixes in the background outside the mask).
    """

    iqr_factor: float = 1.5
    min_points: int = 5
    min_confidence: float = 1.0
    depth_median: int = 0

    def __post_init__(self) -> None:
        if not self.iqr_factor >= 0:
            raise InputError(f"iqr_factor must be >= 0, got {self.iqr_factor}")
        if not self.min_confidence >= 1.0:
            raise InputError(f"min_confidence must be >= 1 (CUT3R's confidence is), got "
                             f"{self.min_confidence}")
        if self.min_points < 1:
            raise InputError(f"min_points must be >= 1, got {self.min_points}")
        if self.depth_median < 0 or (self.depth_median and self.depth_median % 2 == 0):
            raise InputError(f"depth_median must be 0 or an odd window, got {self.depth_median}")


@dataclass(frozen=True)
class Cluster:
    """The lifted cluster of detection ``det_index`` of a frame.

    ``points_world (N, 3)`` float32 are the points kept by the filter, ``n_points`` = N
    of the ``n_raw`` finite, confident points under the mask; ``centroid (3,)`` is their
    mean and ``extent (3,)`` their axis-aligned size (zeros when none is kept). A dropped
    cluster has ``centroid`` None and ``dropped`` says why.
    """

    det_index: int
    points_world: np.ndarray
    centroid: np.ndarray | None
    n_raw: int
    n_points: int
    extent: np.ndarray
    dropped: str | None


@lru_cache(maxsize=8)
def _source_grid(layout: Cut3rLayout) -> tuple[np.ndarray, np.ndarray]:
    """The video row of each model row (H',) and the video column of each model column
    (W',): `source_pixels` is their outer combination, and both are non-decreasing."""
    w, h = layout.model
    source = layout.source_pixels().reshape(h, w)
    return source[:, 0] // layout.width, source[0, :] % layout.width


Box = tuple[int, int, int, int]  # (y0, y1, x0, x1) pixels, ends exclusive


def mask_shape(mask: np.ndarray | Mapping) -> tuple[int, ...]:
    """(H, W) of a bool mask or a COCO RLE (its ``size``)."""
    if isinstance(mask, Mapping):
        return tuple(int(s) for s in mask.get("size", ()))
    return np.shape(mask)


def mask_crop(mask: np.ndarray | Mapping) -> tuple[Box, np.ndarray] | None:
    """The foreground's box (y0, y1, x0, x1), ends exclusive, and the mask inside it, bool
    (y1 - y0, x1 - x0); None when the mask is empty. An RLE is expanded only over the
    columns its foreground spans, never over the whole image."""
    if isinstance(mask, Mapping):
        (height, _), runs = rle.runs(mask)
        ends = np.cumsum(runs)  # (R,) one past each run's last flat (column-major) index
        foreground = np.flatnonzero(runs[1::2]) * 2 + 1  # runs alternate, background first
        if not len(foreground):
            return None
        x0 = int((ends[foreground[0]] - runs[foreground[0]]) // height)
        x1 = int((ends[foreground[-1]] - 1) // height) + 1
        # Each run clipped to the flat range of columns x0..x1.
        lengths = np.clip(np.minimum(ends, x1 * height) - np.maximum(ends - runs, x0 * height),
                          0, None)
        values = np.arange(len(runs)) % 2 == 1
        slab = np.repeat(values, lengths).reshape(x1 - x0, height).T
    else:
        mask = np.asarray(mask, dtype=bool)
        cols = np.flatnonzero(mask.any(axis=0))
        if not len(cols):
            return None
        x0, x1 = int(cols[0]), int(cols[-1]) + 1
        slab = mask[:, x0:x1]
    rows = np.flatnonzero(slab.any(axis=1))
    y0, y1 = int(rows[0]), int(rows[-1]) + 1
    return (y0, y1, x0, x1), slab[y0:y1]


def _checked(mask: np.ndarray | Mapping, shape: tuple[int, int], index: int
             ) -> np.ndarray | Mapping:
    """Mask ``index`` as an RLE or a bool array, checked against the video's size."""
    if not isinstance(mask, Mapping):
        mask = np.asarray(mask)
        mask = mask if mask.dtype == np.bool_ else mask != 0
    if mask_shape(mask) != shape:
        raise InputError(f"mask {index} is {mask_shape(mask)}, the video frame is {shape}")
    return mask


def _filter(points: np.ndarray, iqr_factor: float) -> np.ndarray:
    """The (N,) bool of points (N, 3) whose distance to their mean is inside the IQR fence."""
    distance = np.linalg.norm(points - points.mean(axis=0), axis=1)
    q1, q3 = np.percentile(distance, [25.0, 75.0])
    fence = iqr_factor * (q3 - q1)
    return (distance >= q1 - fence) & (distance <= q3 + fence)


def masked_median(depth: np.ndarray, inside: np.ndarray, window: int) -> np.ndarray:
    """``depth (H, W)`` where ``inside (H, W)``, each value replaced by the median of the
    inside values in the ``window`` x ``window`` square around it (itself included); NaN
    outside."""
    half = window // 2
    values = np.pad(np.where(inside, depth, np.nan), half, constant_values=np.nan)
    stack = np.lib.stride_tricks.sliding_window_view(values, (window, window))
    # Only the inside windows, sorted (NaN last): the median is the middle of each row's
    # n finite values, n >= 1 (the pixel itself).
    rows = np.sort(stack[inside].reshape(-1, window * window), axis=1)
    n = np.count_nonzero(~np.isnan(rows), axis=1)
    index = np.arange(len(rows))
    out = np.full(depth.shape, np.nan)
    out[inside] = 0.5 * (rows[index, (n - 1) // 2] + rows[index, n // 2])
    return out


def _cluster(det_index: int, points: np.ndarray, config: LiftConfig) -> Cluster:
    n_raw = len(points)
    if n_raw == 0:
        return Cluster(det_index, np.empty((0, 3), np.float32), None, 0, 0, np.zeros(3),
                       "no points under the mask")
    if n_raw < config.min_points:
        return Cluster(det_index, points.astype(np.float32), None, n_raw, n_raw,
                       np.ptp(points, axis=0),
                       f"{n_raw} points under the mask (< {config.min_points})")
    kept = points[_filter(points, config.iqr_factor)]
    n_points = len(kept)
    extent = np.ptp(kept, axis=0) if n_points else np.zeros(3)
    if n_points < config.min_points:
        return Cluster(det_index, kept.astype(np.float32), None, n_raw, n_points, extent,
                       f"{n_points} points after the IQR filter (< {config.min_points})")
    return Cluster(det_index, kept.astype(np.float32), kept.mean(axis=0), n_raw, n_points,
                   extent, None)


def lift(recon: Reconstruction, masks: Sequence[np.ndarray | Mapping],
         config: LiftConfig = LiftConfig()) -> list[Cluster]:
    """One `Cluster` per mask, in order; masks are bool (H, W) at the video's resolution
    or COCO RLE dicts of that size."""
    layout = recon.layout
    video_shape = (layout.height, layout.width)
    rows_src, cols_src = _source_grid(layout)
    with np.errstate(invalid="ignore"):  # depth without geometry (inf, nan): ignored below
        points_world = recon.points_world()  # (H', W', 3), once for all masks
    clusters = []
    for det_index, mask in enumerate(masks):
        mask = _checked(mask, video_shape, det_index)
        read = mask_crop(mask)
        if read is None:
            clusters.append(_cluster(det_index, np.empty((0, 3)), config))
            continue
        (y0, y1, x0, x1), crop = read
        # The model rows and columns that sample the mask's box: contiguous, as both maps
        # are non-decreasing.
        r0, r1 = np.searchsorted(rows_src, [y0, y1])
        c0, c1 = np.searchsorted(cols_src, [x0, x1])
        in_box = points_world[r0:r1, c0:c1]
        under = (crop[rows_src[r0:r1] - y0][:, cols_src[c0:c1] - x0]
                 & (recon.conf[r0:r1, c0:c1] >= config.min_confidence)
                 & np.isfinite(in_box).all(axis=-1))
        points = in_box[under]
        if config.depth_median > 1 and len(points):
            # Move each point along its ray to the median depth: p' = eye + (p - eye) d'/d.
            depth = recon.depth[r0:r1, c0:c1]
            smooth = masked_median(depth, under, config.depth_median)[under]
            eye = recon.cam2world[:3, 3]
            points = eye + (points - eye) * (smooth / depth[under])[:, None]
        clusters.append(_cluster(det_index, points, config))
    return clusters


def ground_heights(recon: Reconstruction, masks: Sequence[np.ndarray | Mapping],
                   up_world: np.ndarray, *, inner: int = 3, outer: int = 9
                   ) -> list[float | None]:
    """Per mask (as `lift` takes them), the median height along ``up_world (3,)`` of the
    reconstruction's points in a ring from ``inner`` to ``outer`` model pixels around it
    that no mask covers: the ground the animal stands on, in the same frame's depth as
    its own points (None where the ring has no point). The ring starts ``inner`` pixels
    out because a depth edge smears the animal's depth into its first pixels."""
    import cv2

    layout = recon.layout
    video_shape = (layout.height, layout.width)
    rows_src, cols_src = _source_grid(layout)
    on_model = []
    for i, m in enumerate(masks):
        m = _checked(m, video_shape, i)
        m = rle.decode(m) if isinstance(m, Mapping) else m
        on_model.append(m[rows_src][:, cols_src])
    if not on_model:
        return []
    covered = np.logical_or.reduce(on_model)
    with np.errstate(invalid="ignore"):
        points_world = recon.points_world()
    up = np.asarray(up_world, dtype=float)
    heights = points_world @ up
    free = ~covered & np.isfinite(heights)
    near = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * inner + 1, 2 * inner + 1))
    far = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * outer + 1, 2 * outer + 1))
    out: list[float | None] = []
    for m in on_model:
        m8 = m.astype(np.uint8)
        ring = (cv2.dilate(m8, far) > 0) & ~(cv2.dilate(m8, near) > 0) & free
        out.append(float(np.median(heights[ring])) if ring.any() else None)
    return out
