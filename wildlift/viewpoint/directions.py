"""Where the camera is relative to the animal: Wildbook viewpoint labels, and the camera
directions that would capture a face the flight missed.

Body frame: a semantic box's local axes (x front, y left, z top). The camera's direction
from the animal in that frame has an azimuth (0 front, +90 left, 180 back, -90 right) and
an elevation (+90 straight above).

Wildbook / WBIA label the viewpoint on a 5 x 8 grid (docs/architecture.md §6.8): the ring
front, frontleft, left, backleft, back, backright, right, frontright in 45-degree sectors
centred on those azimuths, with the prefix "up" between 22.5 and 67.5 degrees of
elevation and plain "up" above 67.5 ("down" mirrors it). A drone at any useful height sees
mostly up* viewpoints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wildlift.errors import InputError
from wildlift.geometry import OrientedBoxes

RING = ("front", "frontleft", "left", "backleft", "back", "backright", "right", "frontright")
FACE_AZIMUTH = {"front": 0.0, "left": 90.0, "back": 180.0, "right": -90.0}
"""Body-frame azimuth (degrees) of each flank's outward normal."""


def body_directions(boxes: OrientedBoxes, eye_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth and elevation (N,), degrees, of each camera centre ``eye_world (N, 3)`` seen
    from its semantic box's centre, in the box's body frame."""
    eye = np.asarray(eye_world, dtype=float).reshape(-1, 3)
    if len(eye) != len(boxes):
        raise InputError(f"{len(eye)} camera centres for {len(boxes)} boxes")
    local = np.einsum("nji,nj->ni", boxes.rotation, eye - boxes.center)
    norm = np.linalg.norm(local, axis=1)
    if np.any(norm == 0):
        raise InputError("a camera centre coincides with a box centre")
    unit = local / norm[:, None]
    azimuth = np.degrees(np.arctan2(unit[:, 1], unit[:, 0]))
    elevation = np.degrees(np.arcsin(np.clip(unit[:, 2], -1.0, 1.0)))
    return azimuth, elevation


def wildbook_viewpoint(azimuth_deg: np.ndarray, elevation_deg: np.ndarray) -> np.ndarray:
    """Wildbook viewpoint strings (N,) for body-frame azimuths and elevations (N,)."""
    az = np.asarray(azimuth_deg, dtype=float)
    el = np.asarray(elevation_deg, dtype=float)
    if az.shape != el.shape:
        raise InputError(f"azimuth {az.shape} and elevation {el.shape} differ in shape")
    ring = np.array(RING)[np.round(az / 45.0).astype(int) % 8]
    out = ring.astype(object)
    up, down = el > 22.5, el < -22.5
    out[up] = np.char.add("up", ring[up].astype(str))
    out[down] = np.char.add("down", ring[down].astype(str))
    out[el > 67.5] = "up"
    out[el < -67.5] = "down"
    return out.astype(str)


@dataclass(frozen=True)
class Suggestion:
    """A camera direction that would show ``face`` head-on-ish from a drone.

    ``azimuth_deg`` / ``elevation_deg`` in the animal's body frame (azimuth None for the top);
    ``direction_world (3,)`` the unit direction from the animal to the camera in the
    reconstruction's world; ``bearing_deg`` the compass bearing of that direction
    (clockwise from north) and ``elevation_world_deg`` above the horizon, both None
    without gimbal telemetry."""

    face: str
    azimuth_deg: float | None
    elevation_deg: float
    direction_world: np.ndarray
    bearing_deg: float | None
    elevation_world_deg: float | None


def compass_bearing(direction_world: np.ndarray, cam2world: np.ndarray, gimbal_yaw_deg: float,
                    up_world: np.ndarray) -> float:
    """Compass bearing (degrees clockwise from north, [0, 360)) of a world direction (3,),
    from a frame whose camera looks along gimbal yaw ``gimbal_yaw_deg`` (the SRT's, degrees
    clockwise from north) with world ``up_world (3,)``: the bearing of the camera's
    forward axis is the yaw; any other horizontal direction is that plus its clockwise angle
    from the forward axis seen from above."""
    up = np.asarray(up_world, dtype=float)
    up = up / np.linalg.norm(up)
    forward = np.asarray(cam2world, dtype=float)[:3, 2]
    f = forward - (forward @ up) * up
    d = np.asarray(direction_world, dtype=float)
    d = d - (d @ up) * up
    if np.linalg.norm(f) < 1e-9 or np.linalg.norm(d) < 1e-9:
        raise InputError("no bearing: the camera or the direction is vertical")
    clockwise = np.degrees(np.arctan2(-(up @ np.cross(f, d)), f @ d))
    return float((gimbal_yaw_deg + clockwise) % 360.0)


def suggest(box: OrientedBoxes, face: str, *, elevation_deg: float = 30.0,
            cam2world: np.ndarray | None = None, gimbal_yaw_deg: float | None = None,
            up_world: np.ndarray | None = None) -> Suggestion:
    """Where a camera should be to capture ``face`` of one semantic ``box``: on the face's
    side at ``elevation_deg`` above the body's horizontal (the flanks; a drone cannot fly
    at ground level, and 30 degrees still sees a flank at cos 30 = 0.87), straight above
    for the top. With a frame's pose, gimbal yaw and world up, also in compass terms."""
    if len(box) != 1:
        raise InputError("suggest takes one box")
    if face == "top":
        az, el = None, 90.0
        local = np.array([0.0, 0.0, 1.0])
    elif face in FACE_AZIMUTH:
        if not 0.0 <= elevation_deg < 90.0:
            raise InputError(f"elevation must be in [0, 90) degrees, got {elevation_deg}")
        az, el = FACE_AZIMUTH[face], float(elevation_deg)
        a, e = np.radians(az), np.radians(el)
        local = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    else:
        raise InputError(f"no suggestion for face {face!r}")
    direction = box.rotation[0] @ local
    bearing = elevation_world = None
    if cam2world is not None and gimbal_yaw_deg is not None and up_world is not None:
        up = np.asarray(up_world, dtype=float) / np.linalg.norm(up_world)
        elevation_world = float(np.degrees(np.arcsin(np.clip(direction @ up, -1.0, 1.0))))
        if elevation_world < 89.9:
            bearing = compass_bearing(direction, cam2world, gimbal_yaw_deg, up)
    return Suggestion(face, az, el, direction, bearing, elevation_world)


_COMPASS = ("N", "NNE", "NE", "ENE", "E", "ESE", "SE", "SSE", "S", "SSW", "SW", "WSW", "W",
            "WNW", "NW", "NNW")


_SIDES = {"front": "in front of it", "frontleft": "ahead on its left", "left": "on its left",
          "backleft": "behind on its left", "back": "behind it",
          "backright": "behind on its right", "right": "on its right",
          "frontright": "ahead on its right"}
"""The Wildbook ring's sectors (`RING`) in words."""


def on_the_animal(azimuth: float | None, elevation: float) -> str:
    """Where the camera goes in the animal's own directions."""
    if azimuth is None:
        return f"straight above it (elevation {elevation:.0f}°)"
    side = _SIDES[RING[round(azimuth / 45.0) % 8]]
    whole = round(azimuth)
    # Signed only where the sign says left (+) or right (-): ahead is 0, behind 180.
    signed = f"{abs(whole)}" if whole in (0, 180, -180) else f"{whole:+d}"
    return f"{side}, {elevation:.0f}° up (azimuth {signed}°)"


def by_compass(bearing: float | None, elevation_world: float | None) -> str:
    """Where the camera goes by the compass, from the animal (a ``viewpoint_suggestions``
    row's ``bearing_deg`` and ``elevation_world_deg``)."""
    if elevation_world is None:
        return "unknown: no gimbal yaw in the telemetry"
    if bearing is None:
        return "overhead"
    point = _COMPASS[round(bearing / 22.5) % 16]
    return f"{bearing:.0f}° ({point}) from the animal, {elevation_world:.0f}° above the horizon"
