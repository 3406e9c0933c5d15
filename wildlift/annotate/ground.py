"""Ground snapping: move a box along its own up axis until its base stands on the ground.

The base is the bottom face's centre (`Box.base_center`). Each method estimates the
ground from points in the world frame and returns the new box centre (3,); orientation
and dims are unchanged. Heights are measured along the box's up axis (`Box.up`).
"""

from __future__ import annotations

import numpy as np

from wildlift.annotate.fit import Box
from wildlift.errors import InputError
from wildlift.geometry.checks import as_array

MIN_POINTS = 3
"""The fewest points any method accepts: a plane needs three."""

# Bounds the (M, hypotheses) distance matrix that scores RANSAC planes in one go.
_SCORE_BLOCK = 4_000_000


def _points(points_world: np.ndarray, name: str) -> np.ndarray:
    points = as_array(points_world, name, (None, 3))
    if len(points) < MIN_POINTS:
        raise InputError(f"ground snapping needs at least {MIN_POINTS} {name}, got {len(points)}")
    return points


def _base_to_height(box: Box, ground_height: float) -> np.ndarray:
    """The centre that puts the base at ``ground_height`` along the box's up axis."""
    return box.center + (ground_height - box.base_center @ box.up) * box.up


def nearby(points_world: np.ndarray, box: Box, radius_factor: float = 2.0) -> np.ndarray:
    """Mask (M,) of ``points_world (M, 3)`` whose horizontal distance (perpendicular to the
    box's up) from the box centre is at most ``radius_factor`` x the box's horizontal
    half-diagonal, sqrt(l^2 + w^2) / 2: the neighbourhood the ground is estimated from."""
    points = as_array(points_world, "points_world", (None, 3))
    if not radius_factor > 0:
        raise InputError(f"radius_factor must be > 0, got {radius_factor}")
    offset = points - box.center
    offset -= np.outer(offset @ box.up, box.up)
    radius = radius_factor * 0.5 * float(np.hypot(box.dims[0], box.dims[1]))
    return np.linalg.norm(offset, axis=1) <= radius


def snap_percentile(box: Box, points_world: np.ndarray, q: float = 5.0) -> np.ndarray:
    """New centre (3,) with the base at the ``q``-th percentile of the height of nearby
    scene points ``points_world (M, 3)`` (see `nearby`): for flat ground where most low
    points are terrain; a low percentile rather than the minimum ignores the odd point
    below the surface."""
    points = _points(points_world, "points_world")
    if not 0 <= q <= 100:
        raise InputError(f"q must be a percentile in [0, 100], got {q}")
    return _base_to_height(box, float(np.percentile(points @ box.up, q)))


def snap_track(box: Box, animal_points_world: np.ndarray, q: float = 2.0) -> np.ndarray:
    """New centre (3,) with the base at the ``q``-th percentile height of the animal's own
    points ``animal_points_world (N, 3)``: its hooves, for an animal standing on a
    well-defined surface."""
    points = _points(animal_points_world, "animal_points_world")
    if not 0 <= q <= 100:
        raise InputError(f"q must be a percentile in [0, 100], got {q}")
    return _base_to_height(box, float(np.percentile(points @ box.up, q)))


def fit_ground_plane(points_world: np.ndarray, up_world: np.ndarray, *,
                     threshold: float, max_tilt_deg: float = 30.0, iterations: int = 256,
                     seed: int = 0) -> tuple[np.ndarray, float]:
    """RANSAC plane n . x + d = 0 through ``points_world (M, 3)``: ``(n (3,), d)`` with
    unit n on the side of ``up_world (3,)``.

    ``iterations`` planes through three random points (``seed`` makes it repeatable)
    are scored by their inliers, points within ``threshold`` world units; planes tilted
    more than ``max_tilt_deg`` from up are not ground (a flank, a trunk) and are skipped.
    The best plane is refitted by least squares to its inliers. InputError when no
    sampled plane is flat enough.
    """
    points = _points(points_world, "points_world")
    up = as_array(up_world, "up_world", (3,))
    up = up / np.linalg.norm(up)
    if not threshold > 0 or iterations < 1 or not 0 <= max_tilt_deg < 90:
        raise InputError("need threshold > 0, iterations >= 1 and max_tilt_deg in [0, 90), got "
                         f"{threshold}, {iterations}, {max_tilt_deg}")
    min_up = np.cos(np.radians(max_tilt_deg))
    rng = np.random.default_rng(seed)
    # With replacement: a repeated index gives a zero normal and is dropped with the rest.
    p0, p1, p2 = points[rng.integers(0, len(points), (3, iterations))]
    normals = np.cross(p1 - p0, p2 - p0)
    length = np.linalg.norm(normals, axis=1)
    flat = length > 0
    normals[flat] /= length[flat, None]
    normals *= np.where(normals @ up < 0, -1.0, 1.0)[:, None]
    flat &= normals @ up >= min_up
    if not flat.any():
        raise InputError(f"no ground plane within {max_tilt_deg} degrees of the box's up among "
                         f"{len(points)} points")
    normals, offsets = normals[flat], -np.sum(normals[flat] * p0[flat], axis=1)
    block = max(1, _SCORE_BLOCK // len(points))
    counts = np.concatenate([
        (np.abs(points @ normals[i:i + block].T + offsets[i:i + block]) <= threshold).sum(axis=0)
        for i in range(0, len(normals), block)
    ])
    best = int(np.argmax(counts))
    # Its three sample points are among the inliers, so the refit is always determined.
    inliers = points[np.abs(points @ normals[best] + offsets[best]) <= threshold]
    centroid = inliers.mean(axis=0)
    normal = np.linalg.svd(inliers - centroid, full_matrices=False)[2][-1]
    normal = normal if normal @ up >= 0 else -normal
    if normal @ up < min_up:  # the refit leant past the limit: keep the sampled plane
        return normals[best], float(offsets[best])
    return normal, float(-normal @ centroid)


def snap_ransac(box: Box, points_world: np.ndarray, *, threshold: float | None = None,
                max_tilt_deg: float = 30.0, iterations: int = 256, seed: int = 0
                ) -> np.ndarray:
    """New centre (3,) with the base on the RANSAC ground plane of nearby scene points
    ``points_world (M, 3)`` (see `nearby`, `fit_ground_plane`), moved along the box's up
    axis: robust where vegetation or the animal's body mix with the ground.

    ``threshold`` is the inlier distance in world units; None takes 5 % of the box's
    height, as reconstructions have no metric scale and the box is the local yardstick.
    """
    thr = 0.05 * float(box.dims[2]) if threshold is None else threshold
    normal, offset = fit_ground_plane(points_world, box.up, threshold=thr,
                                      max_tilt_deg=max_tilt_deg, iterations=iterations,
                                      seed=seed)
    base = box.base_center
    # Along up from the base to the plane; n . up >= cos(max_tilt) > 0 keeps it finite.
    travel = -(normal @ base + offset) / (normal @ box.up)
    return box.center + travel * box.up
