"""Reconstruction to the ground: where a point of a frame lies from the drone, in metres
east, north and up (docs/architecture.md §6.10).

A feed-forward reconstruction has its own world, units and drift; the telemetry knows where
the drone is (GPS) and how its camera is turned (gimbal yaw, pitch, roll). A point's
position *in the camera's axes* is what a reconstruction gets right locally (its depth
along the rays of one frame); the gimbal turns it to east-north-up and the video's metres
per unit (`video_scale`) makes it metres. So each frame places its points from its own
drone position and attitude, and a reconstruction's slow drift of pose never reaches the
map.
"""

from __future__ import annotations

import numpy as np

from wildlift.geometry.checks import as_array
from wildlift.geometry.gravity import cam2enu_rotation

ATTITUDES = ("frame", "video")
"""Where each frame's turn to east-north-up comes from: ``frame``, the frame's own gimbal
angles (the default); ``video``, one rotation from the reconstruction's world to
east-north-up for the whole video, the mean over its frames of gimbal against camera."""


def offsets_enu(points_world: np.ndarray, cam2world: np.ndarray, gimbal_ypr: np.ndarray,
                metres_per_unit: float | np.ndarray, *, attitude: str = "frame") -> np.ndarray:
    """Offsets (N, 3) in metres east, north and up from each row's camera centre to its
    point.

    points_world (N, 3) in the reconstruction's world; cam2world (N, 4, 4) the row's frame
    pose (rigid, OpenCV camera); gimbal_ypr (N, 3) that frame's DJI gimbal yaw, pitch and
    roll in degrees; metres_per_unit the scale, one for all rows or (N,) each row's frame's
    own. ``attitude`` as `ATTITUDES`.
    """
    points = as_array(points_world, "points_world", (None, 3))
    pose = as_array(cam2world, "cam2world", (len(points), 4, 4))
    ypr = as_array(gimbal_ypr, "gimbal_ypr", (len(points), 3))
    scale = np.broadcast_to(as_array(metres_per_unit, "metres_per_unit", (...,)),
                            (len(points),))
    if np.any(scale <= 0):
        raise ValueError("metres_per_unit must be positive")
    if attitude not in ATTITUDES:
        raise ValueError(f"attitude must be one of {', '.join(ATTITUDES)}, not {attitude!r}")
    rotation = pose[:, :3, :3]
    offset_world = points - pose[:, :3, 3]
    cam2enu = cam2enu_rotation(ypr[:, 0], ypr[:, 1], ypr[:, 2])
    if attitude == "frame":
        in_camera = np.einsum("nji,nj->ni", rotation, offset_world)
        return scale[:, None] * np.einsum("nij,nj->ni", cam2enu, in_camera)
    world2enu = mean_rotation(cam2enu @ np.swapaxes(rotation, 1, 2))
    return scale[:, None] * offset_world @ world2enu.T


def mean_rotation(rotations: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) nearest the mean of ``rotations (N, 3, 3)`` (the chordal L2
    mean: the SVD projection of their sum onto SO(3))."""
    R = as_array(rotations, "rotations", (None, 3, 3))
    if len(R) == 0:
        raise ValueError("no rotations to average")
    u, _, vt = np.linalg.svd(R.sum(axis=0))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def bearing_deg(east: np.ndarray, north: np.ndarray) -> np.ndarray:
    """Compass bearings (...) in degrees [0, 360), clockwise from north, of directions
    given by their east and north components."""
    return np.degrees(np.arctan2(east, north)) % 360.0
