"""The simulated drone: where it flies, where the gimbal points, and the camera that gives.

Gimbal angles follow DJI's telemetry convention (docs/architecture.md §6.4): degrees,
yaw clockwise from north, pitch positive upwards (-90 = nadir), roll positive when the
right side goes down, composed as Z-Y-X (yaw, then pitch, then roll) in NED. Cameras are
OpenCV (x right, y down, z forward) and poses are cam2world in the sim's ENU world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wildlift.geometry.gravity import cam2enu_rotation

FULL_FRAME_DIAGONAL_MM = 43.2666  # 36 x 24 mm: what "35 mm equivalent" focal lengths refer to


def aim(eye: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gimbal yaw and pitch (degrees, (F,)) that look from ``eye (F, 3)`` at ``target (F, 3)``."""
    d = target - eye
    yaw = np.degrees(np.arctan2(d[:, 0], d[:, 1]))
    pitch = np.degrees(np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1])))
    return yaw, pitch


def focal_pixels(focal_mm: np.ndarray, width: int, height: int) -> np.ndarray:
    """Focal length in pixels of a 35 mm-equivalent focal length on a width x height image."""
    return np.asarray(focal_mm, dtype=float) * np.hypot(width, height) / FULL_FRAME_DIAGONAL_MM


@dataclass(frozen=True)
class Flight:
    """The camera of every frame (F frames).

    ``cam2world (F, 4, 4)``; ``K (F, 3, 3)``; ``gimbal (F, 3)`` yaw, pitch, roll in
    degrees; ``focal_mm (F,)`` 35 mm-equivalent focal length, zoom included; ``zoom
    (F,)``; ``times (F,)`` seconds from the first frame; ``width``, ``height`` pixels.
    """

    cam2world: np.ndarray
    K: np.ndarray
    gimbal: np.ndarray
    focal_mm: np.ndarray
    zoom: np.ndarray
    times: np.ndarray
    width: int
    height: int

    @property
    def n_frames(self) -> int:
        return len(self.times)

    @property
    def eye(self) -> np.ndarray:
        """Camera centres in the world, (F, 3)."""
        return self.cam2world[:, :3, 3]

    @classmethod
    def build(cls, *, eye: np.ndarray, yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray,
              zoom: np.ndarray, times: np.ndarray, width: int, height: int,
              base_focal_mm: float = 24.0) -> Flight:
        n = len(times)
        cam2world = np.tile(np.eye(4), (n, 1, 1))
        cam2world[:, :3, :3] = cam2enu_rotation(yaw, pitch, roll)
        cam2world[:, :3, 3] = eye
        focal_mm = base_focal_mm * zoom
        f = focal_pixels(focal_mm, width, height)
        K = np.zeros((n, 3, 3))
        K[:, 0, 0] = K[:, 1, 1] = f
        # Principal point at the image centre, as CUT3R assumes (W//2, H//2).
        K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = width // 2, height // 2, 1.0
        yaw_wrapped = (np.asarray(yaw) + 180.0) % 360.0 - 180.0
        gimbal = np.column_stack([yaw_wrapped, pitch, roll])
        return cls(cam2world, K, gimbal, focal_mm, np.asarray(zoom, dtype=float),
                   np.asarray(times, dtype=float), width, height)


def smooth(values: np.ndarray, times: np.ndarray, tau: float) -> np.ndarray:
    """A first-order lag of time constant ``tau`` s over ``values (F, ...)``, as a gimbal
    operator or autopilot follows a target: forward then backward, so no phase delay."""
    out = np.array(values, dtype=float)
    if tau <= 0 or len(out) < 2:
        return out
    alpha = 1 - np.exp(-np.abs(np.diff(times)) / tau)  # (F-1,) between neighbours
    for i in range(1, len(out)):
        out[i] = out[i - 1] + alpha[i - 1] * (out[i] - out[i - 1])
    for i in range(len(out) - 2, -1, -1):
        out[i] = out[i + 1] + alpha[i] * (out[i] - out[i + 1])
    return out


def bump(times: np.ndarray, start: float, rise: float, hold: float, amplitude: float
         ) -> np.ndarray:
    """0 -> amplitude -> 0 with smoothstep ramps of ``rise`` s and a plateau of ``hold`` s."""

    def ramp(x: np.ndarray) -> np.ndarray:
        x = np.clip(x, 0, 1)
        return x * x * (3 - 2 * x)

    up = ramp((times - start) / rise)
    down = ramp((times - start - rise - hold) / rise)
    return amplitude * (up - down)


def orbit(targets: np.ndarray, times: np.ndarray, *, radius: float, altitude: float,
          period: float, start_angle: float, ground_z: np.ndarray) -> np.ndarray:
    """Eyes (F, 3) circling ``targets (F, 3)`` at ``radius`` m and ``altitude`` m above the
    ground at the target, one turn per ``period`` s (negative: clockwise)."""
    angle = start_angle + 2 * np.pi * times / period
    eye = np.empty((len(times), 3))
    eye[:, 0] = targets[:, 0] + radius * np.cos(angle)
    eye[:, 1] = targets[:, 1] + radius * np.sin(angle)
    eye[:, 2] = ground_z + altitude
    return eye


def follow(targets: np.ndarray, times: np.ndarray, *, distance: float, altitude: float,
           bearing: float, ground_z: np.ndarray) -> np.ndarray:
    """Eyes (F, 3) that keep ``distance`` m from the target on the side ``bearing`` radians
    (ENU, from east, counter-clockwise) at ``altitude`` m, with autopilot lag."""
    offset = distance * np.array([np.cos(bearing), np.sin(bearing)])
    eye = np.column_stack([targets[:, :2] + offset, ground_z + altitude])
    return smooth(eye, times, 1.0)


def flyover(times: np.ndarray, *, start: np.ndarray, end: np.ndarray, altitude: float
            ) -> np.ndarray:
    """Eyes (F, 3) on a straight line from ``start (2,)`` to ``end (2,)`` at ``altitude``."""
    s = (times - times[0]) / max(times[-1] - times[0], 1e-9)
    xy = start[None, :] + s[:, None] * (end - start)[None, :]
    return np.column_stack([xy, np.full(len(times), altitude)])
