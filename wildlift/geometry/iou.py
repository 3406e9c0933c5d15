"""Intersection over union of oriented 3D boxes, exactly, by convex polytope intersection.

Two boxes are 12 half-spaces; their intersection is a convex polytope whose vertices
scipy's Qhull finds from a point strictly inside it (the Chebyshev centre, by a linear
programme), and whose volume is that of their convex hull. No sampling, no Euler angles.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

from wildlift.geometry.boxes import OrientedBoxes


def _halfspaces(center: np.ndarray, dims: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(6, 4) rows [n, -n.c - h] with n.x + offset <= 0 inside, n the outward face normals."""
    normals = np.concatenate([rotation.T, -rotation.T])  # (6, 3): +x, +y, +z, -x, -y, -z
    half = np.concatenate([dims, dims]) / 2
    return np.column_stack([normals, -(normals @ center) - half])


def intersection_volume(a: OrientedBoxes, i: int, b: OrientedBoxes, j: int) -> float:
    """Volume shared by box ``i`` of ``a`` and box ``j`` of ``b``."""
    spaces = np.concatenate([
        _halfspaces(a.center[i], a.dims[i], a.rotation[i]),
        _halfspaces(b.center[j], b.dims[j], b.rotation[j]),
    ])
    normals, offsets = spaces[:, :3], spaces[:, 3]
    # Chebyshev centre: maximise r with n.x + r |n| <= -offset (|n| = 1 here).
    result = linprog(c=[0, 0, 0, -1], A_ub=np.column_stack([normals, np.ones(len(spaces))]),
                     b_ub=-offsets, bounds=[(None, None)] * 3 + [(0, None)], method="highs")
    if not result.success or result.x[3] <= 1e-9 * float(np.max(np.abs(offsets)) + 1.0):
        return 0.0  # disjoint, or touching along a face, edge or corner
    try:
        vertices = HalfspaceIntersection(spaces, result.x[:3]).intersections
        return float(ConvexHull(vertices).volume)
    except QhullError:
        return 0.0


def iou_3d(a: OrientedBoxes, b: OrientedBoxes) -> np.ndarray:
    """IoU of each pair (a[k], b[k]) of boxes: (N,) for N boxes in each."""
    if len(a) != len(b):
        raise ValueError(f"iou_3d compares boxes pairwise: {len(a)} vs {len(b)}")
    volume_a = np.prod(a.dims, axis=1)
    volume_b = np.prod(b.dims, axis=1)
    out = np.empty(len(a))
    for k in range(len(a)):
        inter = intersection_volume(a, k, b, k)
        out[k] = inter / (volume_a[k] + volume_b[k] - inter)
    return out
