"""Body plans of the simulated species: ellipsoid parts in a metric body frame.

Body frame: origin on the ground below the torso centre, x to the front (heading),
y to the animal's left, z up. Sizes are adult averages from field guides (rhino: white
rhino; elephant: African savanna elephant; zebra: plains zebra; giraffe: Masai giraffe)
so that a box fitted to the points has the proportions of the real animal, and head,
neck and legs make the fit less trivial than a single ellipsoid would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SPECIES = ("rhino", "elephant", "zebra", "giraffe")


@dataclass(frozen=True)
class Part:
    """One ellipsoid of a body plan.

    ``center`` (3,) and ``semi_axes`` (3,) are in metres in the body frame; the part's
    first axis points at ``elevation`` radians above the body's x axis (a rotation
    about body y). ``leg`` is 0..3 (front-left, front-right, hind-left, hind-right)
    for parts that swing with the gait about ``pivot`` (3,); ``neck`` marks the parts
    that lower about the shoulder ``pivot`` when the animal grazes.
    """

    name: str
    center: tuple[float, float, float]
    semi_axes: tuple[float, float, float]
    elevation: float = 0.0
    leg: int | None = None
    neck: bool = False
    pivot: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Species:
    """A species: its parts, its gait and its appearance."""

    name: str
    parts: tuple[Part, ...]
    walk_speed: float  # m/s, a relaxed walk
    stride: float  # m per gait cycle
    grazes: bool
    graze_angle: float  # radians the neck lowers when grazing
    base_rgb: tuple[float, float, float]
    pattern: str  # "stripes", "patches", "wrinkles", "plain"


def _leg_parts(
    x_front: float, x_hind: float, half_width: float, length: float, radius: float
) -> tuple[Part, ...]:
    legs = []
    for index, (x, y) in enumerate(
        ((x_front, half_width), (x_front, -half_width), (x_hind, half_width), (x_hind, -half_width))
    ):
        legs.append(
            Part(
                name=("front_left", "front_right", "hind_left", "hind_right")[index] + "_leg",
                center=(x, y, length / 2),
                semi_axes=(length / 2, radius, radius),
                elevation=np.pi / 2,
                leg=index,
                pivot=(x, y, length),
            )
        )
    return tuple(legs)


def _along(start: tuple[float, float], elevation: float, length: float) -> tuple[float, float]:
    """The midpoint (x, z) of a segment of ``length`` leaving ``start`` at ``elevation``."""
    return (
        start[0] + 0.5 * length * np.cos(elevation),
        start[1] + 0.5 * length * np.sin(elevation),
    )


def _end(start: tuple[float, float], elevation: float, length: float) -> tuple[float, float]:
    return (start[0] + length * np.cos(elevation), start[1] + length * np.sin(elevation))


def _zebra() -> Species:
    leg = 0.78
    torso_z = leg + 0.27
    shoulder = (0.62, torso_z + 0.12)
    neck_el, neck_len = np.radians(48), 0.72
    nx, nz = _along(shoulder, neck_el, neck_len)
    head_start = _end(shoulder, neck_el, neck_len)
    head_el, head_len = np.radians(-55), 0.56
    hx, hz = _along(head_start, head_el, head_len)
    parts = (
        Part("torso", (0.0, 0.0, torso_z), (0.78, 0.29, 0.29)),
        Part("neck", (nx, 0.0, nz), (neck_len / 2, 0.11, 0.19), neck_el, neck=True,
             pivot=(shoulder[0], 0.0, shoulder[1])),
        Part("head", (hx, 0.0, hz), (head_len / 2, 0.10, 0.13), head_el, neck=True,
             pivot=(shoulder[0], 0.0, shoulder[1])),
        Part("tail", (-0.86, 0.0, torso_z - 0.12), (0.28, 0.04, 0.04), np.radians(-70)),
        *_leg_parts(0.52, -0.55, 0.16, leg, 0.06),
    )
    return Species("zebra", parts, walk_speed=1.3, stride=1.6, grazes=True,
                   graze_angle=np.radians(85), base_rgb=(0.93, 0.92, 0.88), pattern="stripes")


def _rhino() -> Species:
    leg = 0.62
    torso_z = leg + 0.58
    shoulder = (1.25, torso_z + 0.1)
    neck_el, neck_len = np.radians(-15), 0.6
    nx, nz = _along(shoulder, neck_el, neck_len)
    head_start = _end(shoulder, neck_el, neck_len)
    head_el, head_len = np.radians(-28), 0.95
    hx, hz = _along(head_start, head_el, head_len)
    horn_base = (head_start[0] + 0.85 * head_len * np.cos(head_el),
                 head_start[1] + 0.85 * head_len * np.sin(head_el) + 0.12)
    horn_el = np.radians(62)
    ox, oz = _along(horn_base, horn_el, 0.5)
    parts = (
        Part("torso", (0.0, 0.0, torso_z), (1.45, 0.66, 0.6)),
        Part("neck", (nx, 0.0, nz), (neck_len / 2, 0.42, 0.42), neck_el, neck=True,
             pivot=(shoulder[0], 0.0, shoulder[1])),
        Part("head", (hx, 0.0, hz), (head_len / 2, 0.3, 0.3), head_el, neck=True,
             pivot=(shoulder[0], 0.0, shoulder[1])),
        Part("horn", (ox, 0.0, oz), (0.25, 0.07, 0.07), horn_el, neck=True,
             pivot=(shoulder[0], 0.0, shoulder[1])),
        Part("tail", (-1.5, 0.0, torso_z), (0.3, 0.05, 0.05), np.radians(-60)),
        *_leg_parts(0.95, -0.95, 0.42, leg, 0.17),
    )
    return Species("rhino", parts, walk_speed=0.8, stride=1.5, grazes=True,
                   graze_angle=np.radians(25), base_rgb=(0.50, 0.47, 0.43), pattern="plain")


def _elephant() -> Species:
    leg = 1.45
    torso_z = leg + 0.9
    head_c = (1.95, torso_z + 0.25)
    trunk_start = (head_c[0] + 0.45, head_c[1] - 0.35)
    trunk_el, trunk_len = np.radians(-78), 1.7
    tx, tz = _along(trunk_start, trunk_el, trunk_len)
    parts = (
        Part("torso", (0.0, 0.0, torso_z), (1.7, 0.9, 0.95)),
        Part("head", (head_c[0], 0.0, head_c[1]), (0.6, 0.5, 0.68)),
        Part("left_ear", (head_c[0] - 0.35, 0.72, head_c[1] + 0.05), (0.5, 0.07, 0.7)),
        Part("right_ear", (head_c[0] - 0.35, -0.72, head_c[1] + 0.05), (0.5, 0.07, 0.7)),
        Part("trunk", (tx, 0.0, tz), (trunk_len / 2, 0.14, 0.14), trunk_el),
        Part("left_tusk", (head_c[0] + 0.55, 0.22, head_c[1] - 0.7), (0.45, 0.06, 0.06),
             np.radians(-25)),
        Part("right_tusk", (head_c[0] + 0.55, -0.22, head_c[1] - 0.7), (0.45, 0.06, 0.06),
             np.radians(-25)),
        Part("tail", (-1.78, 0.0, torso_z - 0.3), (0.55, 0.05, 0.05), np.radians(-80)),
        *_leg_parts(1.05, -1.1, 0.5, leg, 0.28),
    )
    return Species("elephant", parts, walk_speed=1.0, stride=2.2, grazes=False,
                   graze_angle=0.0, base_rgb=(0.44, 0.42, 0.40), pattern="wrinkles")


def _giraffe() -> Species:
    leg = 1.75
    torso_z = leg + 0.45
    shoulder = (0.75, torso_z + 0.3)
    neck_el, neck_len = np.radians(62), 2.0
    nx, nz = _along(shoulder, neck_el, neck_len)
    head_start = _end(shoulder, neck_el, neck_len)
    head_el, head_len = np.radians(-35), 0.62
    hx, hz = _along(head_start, head_el, head_len)
    parts = (
        Part("torso", (0.0, 0.0, torso_z), (1.05, 0.4, 0.48), np.radians(10)),
        Part("neck", (nx, 0.0, nz), (neck_len / 2, 0.14, 0.2), neck_el, neck=True,
             pivot=(shoulder[0], 0.0, shoulder[1])),
        Part("head", (hx, 0.0, hz), (head_len / 2, 0.11, 0.14), head_el, neck=True,
             pivot=(shoulder[0], 0.0, shoulder[1])),
        Part("tail", (-1.1, 0.0, torso_z - 0.35), (0.45, 0.04, 0.04), np.radians(-80)),
        *_leg_parts(0.65, -0.7, 0.22, leg, 0.075),
    )
    return Species("giraffe", parts, walk_speed=1.0, stride=2.8, grazes=False,
                   graze_angle=0.0, base_rgb=(0.80, 0.62, 0.38), pattern="patches")


SPECIES_PLANS: dict[str, Species] = {
    s.name: s for s in (_rhino(), _elephant(), _zebra(), _giraffe())
}


def rotation_y(angle: np.ndarray) -> np.ndarray:
    """Rotations about the body y axis, (...,) -> (..., 3, 3); positive lifts +x to -z."""
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack(
        [np.stack([c, zero, s], -1), np.stack([zero, one, zero], -1), np.stack([-s, zero, c], -1)],
        -2,
    )


def posed_parts(
    species: Species, scale: float, gait_phase: float, gait_amplitude: float, graze: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The parts of one animal in one pose, in its body frame.

    ``gait_phase`` is in cycles, ``gait_amplitude`` in radians of leg swing, ``graze``
    in [0, 1] (how far the neck is lowered). Returns ``centers_body (P, 3)``,
    ``rotations_body (P, 3, 3)`` (part axes to body) and ``semi_axes (P, 3)``, all
    scaled by ``scale``.
    """
    n = len(species.parts)
    centers = np.empty((n, 3))
    rotations = np.empty((n, 3, 3))
    semi = np.empty((n, 3))
    for i, part in enumerate(species.parts):
        center = np.asarray(part.center, dtype=float)
        # Elevation lifts the part's axis above body x, i.e. a negative rotation about y.
        rotation = rotation_y(np.asarray(-part.elevation))
        swing = None
        if part.leg is not None:
            # Diagonal pairs move together (front-left with hind-right), as in a walk.
            offset = 0.0 if part.leg in (0, 3) else 0.5
            swing = gait_amplitude * np.sin(2 * np.pi * (gait_phase + offset))
        elif part.neck and graze > 0:
            swing = graze * species.graze_angle
        if swing is not None and part.pivot is not None:
            turn = rotation_y(np.asarray(swing))
            pivot = np.asarray(part.pivot, dtype=float)
            center = pivot + turn @ (center - pivot)
            rotation = turn @ rotation
        centers[i] = center * scale
        rotations[i] = rotation
        semi[i] = np.asarray(part.semi_axes, dtype=float) * scale
    return centers, rotations, semi


def ellipsoid_extent(
    centers: np.ndarray, rotations: np.ndarray, semi_axes: np.ndarray, axes: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact extent of a union of ellipsoids along unit ``axes (K, 3)``.

    ``centers (P, 3)``, ``rotations (P, 3, 3)`` and ``semi_axes (P, 3)`` are in one frame.
    Returns ``low (K,)`` and ``high (K,)``: the support function of each ellipsoid along
    u is c.u +- |diag(a) R^T u|.
    """
    local = np.einsum("pji,kj->pki", rotations, axes)  # (P, K, 3) = R^T u
    reach = np.linalg.norm(local * semi_axes[:, None, :], axis=-1)  # (P, K)
    along = centers @ axes.T  # (P, K)
    return (along - reach).min(axis=0), (along + reach).max(axis=0)
