"""Gravity from the gimbal: the ground normal in camera axes and "up" in the world.

Cameras are OpenCV (x right, y down, z forward); "world" is the reconstruction's.
"""

from __future__ import annotations

import numpy as np

from wildlift.geometry.checks import as_array, unit


def ground_normal_cam(pitch_deg: float | np.ndarray, roll_deg: float | np.ndarray) -> np.ndarray:
    """Gravity ("down") as unit vectors (..., 3) in OpenCV camera axes, from DJI gimbal
    pitch and roll (...) in degrees (pitch positive up, -90 nadir; roll positive right
    side down). Yaw does not enter: it turns about gravity.

    DJI composes yaw, pitch, roll as Z-Y-X (docs/architecture.md §6.4), which puts gravity
    at [sin r cos p, cos r cos p, -sin p]. The paper's Equation 2,
    [sin r, cos p cos r, -sin p cos r], applies roll first: it is the same vector at
    r = 0 and otherwise off by |r| (1 - cos p) to first order (1.4 degrees at r = 3,
    p = -57). We use the exact composition: it costs nothing and keeps the error budget
    for the reconstruction's own rotations.
    """
    p = np.radians(as_array(pitch_deg, "pitch_deg", (...,)))
    r = np.radians(as_array(roll_deg, "roll_deg", (...,)))
    p, r = np.broadcast_arrays(p, r)
    return np.stack([np.sin(r) * np.cos(p), np.cos(r) * np.cos(p), -np.sin(p)], axis=-1)


def up_world(cam2world: np.ndarray, pitch_deg: float | np.ndarray,
             roll_deg: float | np.ndarray) -> np.ndarray:
    """Unit "up" (..., 3) in the reconstruction world: -(R_cam2world @ n_cam).

    ``cam2world (..., 4, 4)`` is the frame's pose; pitch and roll (...) broadcast with it.
    The rotation block is normalised away, so a similarity pose (scaled) also works.
    """
    pose = as_array(cam2world, "cam2world", (..., 4, 4))
    down_cam = ground_normal_cam(pitch_deg, roll_deg)
    down_world = np.einsum("...ij,...j->...i", pose[..., :3, :3], down_cam)
    return -unit(down_world, "R_cam2world @ n_cam")


# Columns: camera x (right), y (down), z (forward) in gimbal axes (forward, right, down).
_CAM_IN_GIMBAL = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
# ENU from NED: east = NED y, north = NED x, up = -NED z.
_ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def cam2enu_rotation(yaw_deg: float | np.ndarray, pitch_deg: float | np.ndarray,
                     roll_deg: float | np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) from OpenCV camera axes to east-north-up, from DJI gimbal yaw
    (clockwise from north), pitch and roll in degrees (...), composed Z-Y-X in NED
    (docs/architecture.md §6.4). Its column 2 is the view direction, whose compass bearing
    is the yaw; ``-R.T @ [0, 0, 1]`` is `ground_normal_cam`."""
    y, p, r = (np.radians(np.asarray(a, dtype=float))
               for a in np.broadcast_arrays(yaw_deg, pitch_deg, roll_deg))
    cy, sy, cp, sp, cr, sr = np.cos(y), np.sin(y), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    zero, one = np.zeros_like(cy), np.ones_like(cy)
    yaw = np.stack([np.stack([cy, -sy, zero], -1), np.stack([sy, cy, zero], -1),
                    np.stack([zero, zero, one], -1)], -2)
    pitch = np.stack([np.stack([cp, zero, sp], -1), np.stack([zero, one, zero], -1),
                      np.stack([-sp, zero, cp], -1)], -2)
    roll = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, cr, -sr], -1),
                     np.stack([zero, sr, cr], -1)], -2)
    return _ENU_FROM_NED @ yaw @ pitch @ roll @ _CAM_IN_GIMBAL
