"""The simulated world: terrain, vegetation and moving animals, in a metric world frame.

World frame: x east, y north, z up, metres, origin on the ground at the scene centre.
Everything here is a pure function of its arguments and a seeded generator; the renderer
and the ground truth read the per-frame arrays these classes hold.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from wildlift.geometry import matrix_to_quat
from wildlift.sim.species import SPECIES_PLANS, Species, ellipsoid_extent, posed_parts


@dataclass(frozen=True)
class Terrain:
    """Gently undulating ground: a height grid, bilinearly interpolated.

    ``heights (N, N)`` metres at spacing ``cell`` metres, row j / column i at world
    ``origin + (i, j) * cell``. The grid is a sum of long plane waves tapered to zero
    at its rim; beyond the grid the ground is the plane z = 0. A grid rather than the
    waves themselves because the renderer evaluates the ground a million times a frame
    and a gather is far cheaper than a sine.
    """

    heights: np.ndarray
    cell: float
    origin: np.ndarray

    @classmethod
    def random(cls, rng: np.random.Generator, relief: float = 1.0, half_size: float = 512.0,
               cell: float = 1.0) -> Terrain:
        """Four waves of 50-160 m wavelength whose amplitudes sum to ``relief`` metres."""
        k = 4
        wavelength = rng.uniform(50.0, 160.0, k)
        angle = rng.uniform(0, 2 * np.pi, k)
        wave = (2 * np.pi / wavelength)[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
        weights = rng.uniform(0.5, 1.0, k)
        amplitude = relief * weights / weights.sum()
        phase = rng.uniform(0, 2 * np.pi, k)
        n = int(round(2 * half_size / cell)) + 1
        axis = -half_size + cell * np.arange(n)
        x, y = np.meshgrid(axis, axis)
        heights = np.zeros((n, n))
        for a, w, p in zip(amplitude, wave, phase, strict=True):
            heights += a * np.sin(w[0] * x + w[1] * y + p)
        # Taper to the flat plane well inside the rim, so the grid edge is z = 0 exactly.
        r = np.maximum(np.abs(x), np.abs(y)) / half_size
        taper = np.clip((0.95 - r) / 0.35, 0, 1)
        heights *= taper * taper * (3 - 2 * taper)
        return cls(heights, cell, np.array([-half_size, -half_size]))

    def _locate(self, x: np.ndarray, y: np.ndarray):
        n = self.heights.shape[0]
        gx = np.clip((x - self.origin[0]) * (1.0 / self.cell), 0, n - 1.000001)
        gy = np.clip((y - self.origin[1]) * (1.0 / self.cell), 0, n - 1.000001)
        i = gx.astype(np.intp)
        j = gy.astype(np.intp)
        idx = j * n + i
        flat = self.heights.ravel()
        return (gx - i, gy - j, flat.take(idx), flat.take(idx + 1), flat.take(idx + n),
                flat.take(idx + (n + 1)))

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        fx, fy, h00, h10, h01, h11 = self._locate(np.asarray(x), np.asarray(y))
        return (h00 + fx * (h10 - h00)) * (1 - fy) + (h01 + fx * (h11 - h01)) * fy

    def height_and_gradient(self, x: np.ndarray, y: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Height, dz/dx and dz/dy of the interpolated grid."""
        fx, fy, h00, h10, h01, h11 = self._locate(np.asarray(x), np.asarray(y))
        bottom = h00 + fx * (h10 - h00)
        top = h01 + fx * (h11 - h01)
        dx = ((h10 - h00) * (1 - fy) + (h11 - h01) * fy) / self.cell
        return bottom + fy * (top - bottom), dx, (top - bottom) / self.cell

    def normal(self, x: np.ndarray, y: np.ndarray, footprint: float = 1.0) -> np.ndarray:
        """Upward unit normals (..., 3) of the ground averaged over ``footprint`` metres
        (central differences, smooth across grid cells)."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        gx = (self.height(x + footprint, y) - self.height(x - footprint, y)) / (2 * footprint)
        gy = (self.height(x, y + footprint) - self.height(x, y - footprint)) / (2 * footprint)
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    @cached_property
    def max_slope(self) -> float:
        """The steepest slope of any grid cell edge: an upper bound of |dz/ds| along rays."""
        h = self.heights
        return float(max(np.abs(np.diff(h, axis=0)).max(), np.abs(np.diff(h, axis=1)).max())
                     * np.sqrt(2) / self.cell)

    @cached_property
    def max_abs_height(self) -> float:
        return float(np.abs(self.heights).max())


@dataclass(frozen=True)
class Ellipsoids:
    """World-frame ellipsoids: ``centers (P, 3)``, ``rotations (P, 3, 3)`` (local to world),
    ``semi_axes (P, 3)``, ``owner (P,)`` (index of the object each belongs to)."""

    centers: np.ndarray
    rotations: np.ndarray
    semi_axes: np.ndarray
    owner: np.ndarray

    def __len__(self) -> int:
        return len(self.centers)

    def select(self, mask: np.ndarray) -> Ellipsoids:
        return Ellipsoids(self.centers[mask], self.rotations[mask], self.semi_axes[mask],
                          self.owner[mask])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned bounds (3,), (3,) of the union."""
        low, high = ellipsoid_extent(self.centers, self.rotations, self.semi_axes, np.eye(3))
        return low, high


@dataclass(frozen=True)
class Vegetation:
    """Trees (trunk and canopy) and bushes. ``kind``, ``position (V, 3)``, ``height (V,)``
    and ``radius (V,)`` describe each plant; ``shapes`` holds their ellipsoids, owner =
    plant index."""

    kind: tuple[str, ...]
    position: np.ndarray
    height: np.ndarray
    radius: np.ndarray
    shapes: Ellipsoids

    @cached_property
    def plants(self) -> list[tuple[Ellipsoids, np.ndarray, np.ndarray]]:
        """Each plant's ellipsoids and world bounds (low (3,), high (3,)): plants stand still,
        so the renderer reuses these every frame."""
        out = []
        for index in range(len(self.kind)):
            shapes = self.shapes.select(self.shapes.owner == index)
            out.append((shapes, *shapes.bounds()))
        return out

    @classmethod
    def build(cls, terrain: Terrain, plants: list[tuple[str, float, float, float, float]]
              ) -> Vegetation:
        """``plants``: (kind, x, y, height, canopy radius) with kind "tree" or "bush"."""
        centers, semi, owner = [], [], []
        positions = []
        for index, (kind, x, y, height, radius) in enumerate(plants):
            z = float(terrain.height(np.asarray(x), np.asarray(y)))
            positions.append((x, y, z))
            if kind == "tree":
                # An acacia: a thin trunk and a flat umbrella canopy in its upper half.
                canopy_half = max(0.25 * height, 0.6)
                trunk_top = height - canopy_half
                centers.append((x, y, z + trunk_top / 2))
                semi.append((0.12 + 0.02 * height, 0.12 + 0.02 * height, trunk_top / 2 + 0.3))
                owner.append(index)
                centers.append((x, y, z + height - canopy_half))
                semi.append((radius, radius * 0.9, canopy_half))
                owner.append(index)
            elif kind == "bush":
                centers.append((x, y, z + 0.42 * height))
                semi.append((radius, radius * 0.85, 0.58 * height))
                owner.append(index)
            else:
                raise ValueError(f"unknown plant kind {kind!r}")
        n = len(centers)
        shapes = Ellipsoids(
            np.asarray(centers, dtype=float).reshape(n, 3),
            np.broadcast_to(np.eye(3), (n, 3, 3)).copy(),
            np.asarray(semi, dtype=float).reshape(n, 3),
            np.asarray(owner, dtype=np.int64),
        )
        return cls(
            tuple(p[0] for p in plants),
            np.asarray(positions, dtype=float).reshape(len(plants), 3),
            np.asarray([p[3] for p in plants], dtype=float),
            np.asarray([p[4] for p in plants], dtype=float),
            shapes,
        )


@dataclass(frozen=True)
class Path:
    """A ground path through waypoints ``times (K,)`` seconds and ``xy (K, 2)`` metres,
    interpolated by monotone cubics (no overshoot, so a stop stays a stop)."""

    times: np.ndarray
    xy: np.ndarray

    def __post_init__(self) -> None:
        if self.times.ndim != 1 or self.xy.shape != (len(self.times), 2) or len(self.times) < 2:
            raise ValueError("a path needs K >= 2 times and (K, 2) waypoints")
        if np.any(np.diff(self.times) <= 0):
            raise ValueError("path times must increase")

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (F, 2) and velocities (F, 2) at times ``t (F,)``; held beyond the ends."""
        # Imported here: scipy.interpolate costs half a second, and every CLI start would pay.
        from scipy.interpolate import PchipInterpolator

        spline = PchipInterpolator(self.times, self.xy, axis=0, extrapolate=False)
        clipped = np.clip(t, self.times[0], self.times[-1])
        velocity = spline.derivative()(clipped)
        velocity[(t < self.times[0]) | (t > self.times[-1])] = 0.0
        return spline(clipped), velocity


@dataclass(frozen=True)
class Animal:
    """One animal over the whole flight.

    Per frame (F frames): ``position (F, 3)`` of the body origin (on the ground below the
    torso), ``body2world (F, 3, 3)`` with columns front, left, up, ``speed (F,)`` m/s,
    ``gait_phase (F,)`` cycles, ``gait_amplitude (F,)`` radians, ``graze (F,)`` in [0, 1].
    """

    track_id: int
    species: str
    scale: float
    pattern_seed: int
    tint: np.ndarray  # (3,) multiplicative colour jitter of this individual
    position: np.ndarray
    body2world: np.ndarray
    speed: np.ndarray
    gait_phase: np.ndarray
    gait_amplitude: np.ndarray
    graze: np.ndarray

    @property
    def plan(self) -> Species:
        return SPECIES_PLANS[self.species]

    def parts_world(self, frame: int) -> Ellipsoids:
        """The animal's ellipsoids at ``frame`` in the world frame (owner = track_id)."""
        centers, rotations, semi = posed_parts(
            self.plan, self.scale, self.gait_phase[frame], self.gait_amplitude[frame],
            self.graze[frame],
        )
        body2world = self.body2world[frame]
        return Ellipsoids(
            centers @ body2world.T + self.position[frame],
            body2world @ rotations,
            semi,
            np.full(len(centers), self.track_id, dtype=np.int64),
        )

    def box(self, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The tight oriented box of the posed body: center (3,), dims (l, w, h) (3,),
        quaternion wxyz (4,); box axes are the body axes (front, left, up)."""
        centers, rotations, semi = posed_parts(
            self.plan, self.scale, self.gait_phase[frame], self.gait_amplitude[frame],
            self.graze[frame],
        )
        low, high = ellipsoid_extent(centers, rotations, semi, np.eye(3))
        body2world = self.body2world[frame]
        center = body2world @ ((low + high) / 2) + self.position[frame]
        return center, high - low, matrix_to_quat(body2world)


def move_animal(
    *,
    track_id: int,
    species: str,
    path: Path,
    times: np.ndarray,
    terrain: Terrain,
    rng: np.random.Generator,
    scale: float = 1.0,
    initial_heading: float | None = None,
) -> Animal:
    """Animate an animal along ``path`` at ``times (F,)``: heading follows the velocity
    (held while standing), legs swing with distance walked, grazers lower the head when
    they stand, and the body tilts with the ground."""
    plan = SPECIES_PLANS[species]
    xy, velocity = path.sample(times)
    speed = np.linalg.norm(velocity, axis=1)
    heading = np.empty(len(times))
    moving_at = np.flatnonzero(speed > 0.05)
    current = (
        initial_heading
        if initial_heading is not None
        else (float(np.arctan2(*velocity[moving_at[0], ::-1])) if len(moving_at) else 0.0)
    )
    for i in range(len(times)):
        if speed[i] > 0.05:
            current = float(np.arctan2(velocity[i, 1], velocity[i, 0]))
        heading[i] = current
    step = np.diff(times, prepend=times[0])
    distance = np.cumsum(speed * step)
    gait_phase = distance / (plan.stride * scale) + rng.uniform(0, 1)
    gait_amplitude = np.radians(22) * np.clip(speed / plan.walk_speed, 0, 1.3)
    graze = np.zeros(len(times))
    if plan.grazes:
        # The head goes down over ~1.5 s of standing and comes up as the animal walks off.
        target = (speed < 0.1).astype(float)
        level = target[0]
        for i in range(len(times)):
            alpha = 1 - np.exp(-step[i] / 1.5) if i else 1.0
            level += alpha * (target[i] - level)
            graze[i] = level
    z = terrain.height(xy[:, 0], xy[:, 1])
    up = terrain.normal(xy[:, 0], xy[:, 1])
    facing = np.stack([np.cos(heading), np.sin(heading), np.zeros_like(heading)], -1)
    front = facing - np.sum(facing * up, axis=1, keepdims=True) * up
    front /= np.linalg.norm(front, axis=1, keepdims=True)
    left = np.cross(up, front)
    body2world = np.stack([front, left, up], axis=-1)
    return Animal(
        track_id=track_id,
        species=species,
        scale=scale,
        pattern_seed=int(rng.integers(0, 2**31)),
        tint=rng.uniform(0.9, 1.1, 3),
        position=np.column_stack([xy, z]),
        body2world=body2world,
        speed=speed,
        gait_phase=gait_phase,
        gait_amplitude=gait_amplitude,
        graze=graze,
    )


def body_length(species: str, scale: float = 1.0) -> float:
    """Nose-to-tail length (m) of the standing pose: the box length of the body plan."""
    centers, rotations, semi = posed_parts(SPECIES_PLANS[species], scale, 0.0, 0.0, 0.0)
    low, high = ellipsoid_extent(centers, rotations, semi, np.eye(3)[:1])
    return float(high[0] - low[0])
