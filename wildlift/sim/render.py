"""A vectorised CPU ray caster for the simulated scenes.

One ray per pixel centre (integer pixel coordinates, OpenCV camera). Rays are scaled so
their camera-frame z is 1, so the ray parameter of a hit is its depth (camera z). The
ground is a height field solved by safeguarded Newton iterations; animals and plants
are unions of ellipsoids, intersected only inside the screen rectangle their bounds
project to. Shading is Lambertian under one sun with a sky term and distance haze.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from wildlift.geometry import invert_pose
from wildlift.sim.scene import Animal, Ellipsoids, Terrain, Vegetation
from wildlift.sim.species import SPECIES_PLANS

LABEL_SKY = 0
LABEL_GROUND = 1
VEGETATION_BASE = 100
ANIMAL_BASE = 1000
FAR = 3000.0  # metres of camera depth beyond which the ground counts as sky
_NEAR = 0.05


@dataclass(frozen=True)
class RenderedFrame:
    """One rendered frame (H x W pixels).

    ``depth (H, W)`` float32 camera z in metres, inf for sky; ``labels (H, W)`` int32:
    LABEL_SKY, LABEL_GROUND, VEGETATION_BASE + plant, ANIMAL_BASE + track_id;
    ``rgb (H, W, 3)`` uint8 RGB; ``normals (H, W, 3)`` float32 world surface normals;
    ``amodal``: per track id, the slice (rows, cols) of its screen rectangle and the
    bool mask of the pixels whose ray hits it, whatever stands in front.
    """

    depth: np.ndarray
    labels: np.ndarray
    rgb: np.ndarray
    normals: np.ndarray
    amodal: dict[int, tuple[tuple[slice, slice], np.ndarray]]


def intersect_ellipsoids(origin: np.ndarray, dirs: np.ndarray, shapes: Ellipsoids
                         ) -> np.ndarray:
    """Ray parameters ``t (P, M)`` of the nearest hit of rays ``origin (3,) + t * dirs
    (M, 3)`` with each ellipsoid: inf where a ray misses, or where the hit lies behind
    the origin."""
    inv_semi = 1.0 / shapes.semi_axes  # (P, 3)
    # World to each ellipsoid's unit sphere: x_l = diag(1/a) R^T (x - c).
    o_local = np.einsum("pji,pj->pi", shapes.rotations, origin - shapes.centers) * inv_semi
    # d @ R is R^T d for every row; matmul is far quicker than the equivalent einsum.
    d_local = np.matmul(dirs, shapes.rotations) * inv_semi[:, None, :]
    a = np.sum(d_local * d_local, axis=-1)
    b = np.matmul(d_local, o_local[:, :, None])[..., 0]
    c = np.einsum("pi,pi->p", o_local, o_local) - 1.0
    disc = b * b - a * c[:, None]
    hit = disc >= 0
    t = np.full(a.shape, np.inf)
    t[hit] = (-b[hit] - np.sqrt(disc[hit])) / a[hit]
    t[t < _NEAR] = np.inf
    return t


def ellipsoid_normals(points: np.ndarray, shapes: Ellipsoids, part: np.ndarray) -> np.ndarray:
    """Outward unit normals (M, 3) at ``points (M, 3)`` on the surface of ellipsoid
    ``part (M,)`` of ``shapes``: the gradient R diag(1/a^2) R^T (p - c)."""
    rotation = shapes.rotations[part]
    local = np.einsum("mji,mj->mi", rotation, points - shapes.centers[part])
    n = np.einsum("mij,mj->mi", rotation, local / shapes.semi_axes[part] ** 2)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def segment_blocked(origin: np.ndarray, targets: np.ndarray, shapes: Ellipsoids,
                    margin: float = 1e-3) -> np.ndarray:
    """Whether the segment from ``origin (3,)`` to each of ``targets (M, 3)`` passes
    through any of ``shapes`` before reaching the target: (M,) bool."""
    if len(shapes) == 0 or len(targets) == 0:
        return np.zeros(len(targets), dtype=bool)
    t = intersect_ellipsoids(origin, targets - origin, shapes)
    return np.any(t < 1.0 - margin, axis=0)


def ground_hits(terrain: Terrain, origin: np.ndarray, dirs: np.ndarray,
                shape: tuple[int, int] | None = None, step: int = 8,
                slope_out: np.ndarray | None = None) -> np.ndarray:
    """Ray parameters (M,) of the first ground hit of ``origin (3,) + t * dirs (M, 3)``,
    inf for rays that miss within FAR. With ``shape``, ``slope_out (M, 2)`` if given
    receives the ground's dz/dx, dz/dy at each hit.

    With the image ``shape`` (H, W) of the rays, every ``step``-th ray is solved in full
    and the rest start from the interpolated solution: two Newton steps finish them where
    the coarse solution is smooth around them, the full solve takes the others.
    """
    if shape is None or min(shape) < 4 * step:
        t = _ground_hits_full(terrain, origin, dirs)
        if slope_out is not None:
            hit = np.flatnonzero(np.isfinite(t))
            p = origin + t[hit, None] * dirs[hit]
            _, slope_out[hit, 0], slope_out[hit, 1] = terrain.height_and_gradient(p[:, 0],
                                                                                 p[:, 1])
        return t
    h, w = shape
    rows = np.unique(np.append(np.arange(0, h, step), h - 1))
    cols = np.unique(np.append(np.arange(0, w, step), w - 1))
    grid = dirs.reshape(h, w, 3)
    coarse = _ground_hits_full(terrain, origin, grid[rows][:, cols].reshape(-1, 3))
    coarse = coarse.reshape(len(rows), len(cols))
    # Bilinear interpolation of the coarse solution, and how much it varies per cell.
    i = np.clip(np.searchsorted(rows, np.arange(h), side="right") - 1, 0, len(rows) - 2)
    j = np.clip(np.searchsorted(cols, np.arange(w), side="right") - 1, 0, len(cols) - 2)
    fy = ((np.arange(h) - rows[i]) / (rows[i + 1] - rows[i]))[:, None]
    fx = ((np.arange(w) - cols[j]) / (cols[j + 1] - cols[j]))[None, :]
    c00, c01 = coarse[i][:, j], coarse[i][:, j + 1]
    c10, c11 = coarse[i + 1][:, j], coarse[i + 1][:, j + 1]
    corners = np.stack([c00, c01, c10, c11])
    smooth = np.all(np.isfinite(corners), axis=0)
    with np.errstate(invalid="ignore"):
        smooth &= corners.max(axis=0) <= 1.1 * corners.min(axis=0)
        guess = (c00 * (1 - fx) + c01 * fx) * (1 - fy) + (c10 * (1 - fx) + c11 * fx) * fy
    # Newton on every pixel at once (gathers cost more than the wasted work on the few
    # that are not smooth); those start at 0 and are thrown away.
    smooth = smooth.ravel()
    x = np.where(smooth, guess.ravel(), 0.0)
    dx, dy, dz = np.ascontiguousarray(dirs.T)
    previous = x
    hx = hy = x
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(2):
            height, hx, hy = terrain.height_and_gradient(origin[0] + x * dx,
                                                         origin[1] + x * dy)
            previous = x
            x = x - (origin[2] + x * dz - height) / (dz - hx * dx - hy * dy)
            x[~np.isfinite(x)] = 0.0  # a flat, level ray: keep the grid lookup in range
        # Newton converges quadratically here: a last step under 0.1 mm leaves ~1e-8 m.
        converged = smooth & (x > 0) & (np.abs(x - previous) < 1e-4)
    t = np.where(converged, x, np.inf)
    done = np.flatnonzero(converged)
    if slope_out is not None:
        # The slope where the last step began, within 0.1 mm of the hit: plenty for shading.
        slope_out[done, 0], slope_out[done, 1] = hx[done], hy[done]
    rest = np.flatnonzero(~converged)
    if len(rest):
        t[rest] = _ground_hits_full(terrain, origin, dirs[rest])
        if slope_out is not None:
            hit = rest[np.isfinite(t[rest])]
            p = origin + t[hit, None] * dirs[hit]
            _, slope_out[hit, 0], slope_out[hit, 1] = terrain.height_and_gradient(p[:, 0],
                                                                                 p[:, 1])
    return t


def _ground_hits_full(terrain: Terrain, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """`ground_hits` for every ray on its own.

    The root of g(t) = o_z + t d_z - h(o_xy + t d_xy) lies between the parameters where
    the ray crosses the highest and the lowest ground. Rays steeper than the steepest
    slope cross the ground once; shallower ones are marched first so that the first
    crossing (a rise in front) is the one refined. Newton steps that leave the bracket
    fall back to bisection; each ray stops once it is within a micrometre.
    """
    top = terrain.max_abs_height + 1e-6
    if origin[2] <= top:
        raise ValueError("the camera must fly above the highest ground")
    t = np.full(len(dirs), np.inf)
    idx = np.flatnonzero(dirs[:, 2] < -1e-12)
    d = dirs[idx]
    lo = (origin[2] - top) / -d[:, 2]
    hi = np.minimum((origin[2] + top) / -d[:, 2], FAR)
    keep = lo < hi
    idx, d, lo, hi = idx[keep], d[keep], lo[keep], hi[keep]

    def g(tt: np.ndarray, dd: np.ndarray) -> np.ndarray:
        p = origin + tt[..., None] * dd
        return p[..., 2] - terrain.height(p[..., 0], p[..., 1])

    horizontal = np.hypot(d[:, 0], d[:, 1])
    shallow = np.flatnonzero(-d[:, 2] <= 1.05 * terrain.max_slope * horizontal)
    if len(shallow):
        # March in steps of two grid cells of horizontal travel: the ground between two
        # samples is then within millimetres of linear, so no rise in front is skipped.
        step = 2.0 * terrain.cell / horizontal[shallow]
        s_lo, s_hi, s_d = lo[shallow], hi[shallow], d[shallow]
        prev = s_lo.copy()
        active = np.arange(len(shallow))
        while len(active):
            cur = np.minimum(prev[active] + step[active], s_hi[active])
            below = g(cur, s_d[active]) <= 0
            found = active[below]
            s_lo[found] = prev[found]
            s_hi[found] = cur[below]
            prev[active] = cur
            active = active[~below & (cur < s_hi[active])]
        lo[shallow], hi[shallow] = s_lo, s_hi
    # Rays cut short at FAR may not reach the ground: keep those whose bracket holds it.
    capped = np.flatnonzero(hi >= FAR)
    crossing = np.ones(len(hi), dtype=bool)
    crossing[capped] = g(hi[capped], d[capped]) <= 0
    idx, d, lo, hi = idx[crossing], d[crossing], lo[crossing], hi[crossing]
    # Start where the ray meets the level of the ground below the camera.
    ground_below = float(terrain.height(np.asarray(origin[0]), np.asarray(origin[1])))
    x = np.clip((origin[2] - ground_below) / -d[:, 2], lo, hi)
    active = np.arange(len(x))
    for _ in range(30):
        if not len(active):
            break
        xa, da = x[active], d[active]
        p = origin + xa[:, None] * da
        h, hx, hy = terrain.height_and_gradient(p[:, 0], p[:, 1])
        gx = p[:, 2] - h
        done = np.abs(gx) < 1e-6
        above = gx > 0
        lo[active] = np.where(above, xa, lo[active])
        hi[active] = np.where(above, hi[active], xa)
        slope = da[:, 2] - hx * da[:, 0] - hy * da[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = xa - gx / slope
        la, ha = lo[active], hi[active]
        inside = (newton > la) & (newton < ha)
        x[active] = np.where(done, xa, np.where(inside, newton, 0.5 * (la + ha)))
        active = active[~done & (ha - la > 1e-9)]
    t[idx] = x
    return t


def screen_rect(low: np.ndarray, high: np.ndarray, world2cam: np.ndarray, K: np.ndarray,
                width: int, height: int) -> tuple[slice, slice] | None:
    """The pixel rectangle that world bounds ``low``/``high`` (3,) can cover, or None."""
    corners = np.array(np.meshgrid(*zip(low, high, strict=True), indexing="ij")).reshape(3, -1).T
    cam = corners @ world2cam[:3, :3].T + world2cam[:3, 3]
    if np.all(cam[:, 2] <= _NEAR):
        return None
    if np.any(cam[:, 2] <= _NEAR):
        return slice(0, height), slice(0, width)
    uv = cam[:, :2] / cam[:, 2:3] * np.diag(K)[:2] + K[:2, 2]
    x0, y0 = np.floor(uv.min(axis=0)).astype(int)
    x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + 1
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, width), min(y1, height)
    if x0 >= x1 or y0 >= y1:
        return None
    return slice(y0, y1), slice(x0, x1)


# --- appearance -------------------------------------------------------------------------


def _hash(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, seed: int) -> np.ndarray:
    """Uniform [0, 1) values from integer lattice coordinates (a 32-bit integer mix)."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663)
    h ^= iz.astype(np.int64) * 83492791
    h = (h ^ seed) & 0xFFFFFFFF
    h = ((h >> 16) ^ h) * 0x45D9F3B & 0xFFFFFFFF
    h = ((h >> 16) ^ h) * 0x45D9F3B & 0xFFFFFFFF
    h = (h >> 16) ^ h
    return (h & 0xFFFFFF).astype(np.float64) / float(0x1000000)


def _value_noise(p: np.ndarray, cell: float, seed: int) -> np.ndarray:
    """Smooth 3-D value noise in [0, 1) at points ``p (M, 3)`` with lattice ``cell`` metres."""
    q = p / cell
    i = np.floor(q).astype(np.int64)
    f = q - i
    f = f * f * (3 - 2 * f)
    out = np.zeros(len(p))
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                w = ((f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1])
                     * (f[:, 2] if dz else 1 - f[:, 2]))
                out += w * _hash(i[:, 0] + dx, i[:, 1] + dy, i[:, 2] + dz, seed)
    return out


def _cell_edges(p: np.ndarray, cell: float, seed: int) -> np.ndarray:
    """Distance (cell units) between the nearest and second-nearest jittered lattice point:
    small on the borders of Voronoi cells, which is how giraffe patches look."""
    q = p / cell
    base = np.floor(q).astype(np.int64)
    best = np.full(len(p), np.inf)
    second = np.full(len(p), np.inf)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                c = base + np.array([dx, dy, dz])
                jitter = np.stack([_hash(c[:, 0], c[:, 1], c[:, 2], seed + k) for k in range(3)],
                                  -1)
                dist = np.linalg.norm(c + jitter - q, axis=1)
                second = np.where(dist < best, best, np.minimum(second, dist))
                best = np.minimum(best, dist)
    return second - best


def _grass_tile(seed: int, size: int = 256) -> np.ndarray:
    """A seamless-enough grass and soil tile (size, size, 3) float RGB in [0, 1]."""
    rng = np.random.default_rng(seed)
    fine = rng.random((size, size))
    coarse = cv2.resize(rng.random((size // 16, size // 16)), (size, size),
                        interpolation=cv2.INTER_CUBIC)
    mid = cv2.resize(rng.random((size // 4, size // 4)), (size, size),
                     interpolation=cv2.INTER_LINEAR)
    dry = np.clip(0.55 * coarse + 0.3 * mid + 0.15 * fine, 0, 1)[..., None]
    green = np.array([0.36, 0.46, 0.20])
    straw = np.array([0.66, 0.60, 0.38])
    soil = np.array([0.52, 0.42, 0.30])
    tile = green * (1 - dry) + straw * dry
    bare = np.clip((coarse - 0.72) * 6, 0, 1)[..., None]
    tile = tile * (1 - bare) + soil * bare
    return np.clip(tile * (0.85 + 0.3 * fine[..., None]), 0, 1).astype(np.float32)


@dataclass(frozen=True)
class Look:
    """What the scene looks like: sun direction (3,) (towards the sun), ground tile."""

    sun: np.ndarray
    grass: np.ndarray
    seed: int

    @classmethod
    def random(cls, rng: np.random.Generator) -> Look:
        elevation = np.radians(rng.uniform(35, 65))
        azimuth = rng.uniform(0, 2 * np.pi)
        sun = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                        np.sin(elevation)])
        seed = int(rng.integers(0, 2**31))
        return cls(sun, _grass_tile(seed), seed)




@functools.cache
def _noise_field() -> np.ndarray:
    """Gaussian sensor noise (std 2 grey levels) large enough for 1280 x 720 frames."""
    return np.random.default_rng(20231).normal(0.0, 2.0, (768, 1344, 3)).astype(np.float32)


_SKY_HORIZON = np.array([0.80, 0.86, 0.92])
_SKY_ZENITH = np.array([0.45, 0.62, 0.86])
_HAZE = np.array([0.78, 0.82, 0.86], dtype=np.float32)


@functools.cache
def _part_kinds(species: str) -> np.ndarray:
    """Per part of the species' plan: 1 leg, 2 torso, 3 head, 0 anything else."""

    def kind(name: str) -> int:
        return 1 if name.endswith("_leg") else {"torso": 2, "head": 3}.get(name, 0)

    return np.array([kind(part.name) for part in SPECIES_PLANS[species].parts])


def _animal_colour(animal: Animal, part_index: np.ndarray, p_body: np.ndarray) -> np.ndarray:
    """Albedo (M, 3) of an animal's pixels from body-frame hit points ``p_body (M, 3)``."""
    plan = animal.plan
    base = np.asarray(plan.base_rgb) * animal.tint
    seed = animal.pattern_seed
    kinds = _part_kinds(plan.name)[part_index]
    is_leg = kinds == 1
    scale = animal.scale
    if plan.pattern == "stripes":
        rng = np.random.default_rng(seed)
        wavelength = rng.uniform(0.14, 0.19) * scale
        phase = rng.uniform(0, 2 * np.pi, 2)
        u = np.where(
            is_leg,
            p_body[:, 2] * 1.3,
            p_body[:, 0] + 0.09 * scale * np.sin(p_body[:, 2] * 8 / scale + phase[0]),
        )
        white = np.sin(2 * np.pi * u / wavelength + phase[1]) > -0.1
        torso_low = (kinds == 2) & (p_body[:, 2] < 0.9 * scale)
        white |= torso_low
        colour = np.where(white[:, None], base, np.array([0.08, 0.08, 0.09]))
        muzzle = (kinds == 3) & (p_body[:, 2] < 1.45 * scale) & (p_body[:, 0] > 1.0 * scale)
        colour[muzzle] = (0.12, 0.11, 0.11)
        return colour
    if plan.pattern == "patches":
        edge = _cell_edges(p_body, 0.28 * scale, seed)
        cream = np.array([0.93, 0.88, 0.74])
        patch = base * (0.85 + 0.15 * _value_noise(p_body, 0.5, seed + 7))[:, None]
        line = (edge < 0.12)[:, None] | is_leg[:, None] & (p_body[:, 2:3] < 0.6 * scale)
        return np.where(line, cream, patch)
    if plan.pattern == "wrinkles":
        n = 0.75 + 0.25 * _value_noise(p_body, 0.06 * scale, seed)
        return base * n[:, None]
    mud = np.clip((0.9 * scale - p_body[:, 2]) / (0.6 * scale), 0, 1)[:, None]
    plain = base * (0.92 + 0.12 * _value_noise(p_body, 0.25 * scale, seed))[:, None]
    return plain * (1 - 0.35 * mud) + np.array([0.42, 0.33, 0.25]) * 0.35 * mud


def _plant_colour(kind: str, part: np.ndarray, p: np.ndarray, seed: int) -> np.ndarray:
    noise = _value_noise(p, 0.35, seed)[:, None]
    leaves = np.array([0.20, 0.33, 0.14]) * (0.7 + 0.6 * noise)
    if kind == "bush":
        return leaves * 0.9
    bark = np.array([0.33, 0.26, 0.20]) * (0.8 + 0.4 * noise)
    return np.where((part == 0)[:, None], bark, leaves)


def render(
    *,
    cam2world: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    terrain: Terrain,
    vegetation: Vegetation,
    animals: list[Animal],
    posed: list[Ellipsoids],
    frame: int,
    look: Look,
    noise_rng: np.random.Generator | None = None,
) -> RenderedFrame:
    """Render ``frame``; ``posed`` holds each animal's world ellipsoids at that frame."""
    rotation, eye = cam2world[:3, :3], cam2world[:3, 3]
    # World directions with camera z = 1: R @ [(u - cx)/fx, (v - cy)/fy, 1] splits into a
    # per-column and a per-row term, so one broadcast add builds all of them.
    along_u = ((np.arange(width) - K[0, 2]) / K[0, 0])[:, None] * rotation[:, 0]
    along_v = ((np.arange(height) - K[1, 2]) / K[1, 1])[:, None] * rotation[:, 1] + rotation[:, 2]
    dirs = (along_v[:, None, :] + along_u[None, :, :]).reshape(-1, 3)
    # |dir| per pixel, for the haze: the rotation keeps lengths, so camera rays will do.
    ray_length = np.sqrt(
        (((np.arange(height) - K[1, 2]) / K[1, 1]) ** 2 + 1.0)[:, None]
        + (((np.arange(width) - K[0, 2]) / K[0, 0]) ** 2)[None, :]).ravel()
    n_pix = width * height

    ground_slope = np.zeros((n_pix, 2))
    depth = ground_hits(terrain, eye, dirs, (height, width), slope_out=ground_slope)
    labels = np.where(np.isfinite(depth), LABEL_GROUND, LABEL_SKY).astype(np.int32)
    part = np.full(n_pix, -1, dtype=np.int32)
    normals = np.zeros((n_pix, 3))

    world2cam = invert_pose(cam2world)
    depth2d = depth.reshape(height, width)
    labels2d = labels.reshape(height, width)
    amodal: dict[int, tuple[tuple[slice, slice], np.ndarray]] = {}

    def draw(shapes: Ellipsoids, label: int, track_id: int | None,
             bounds: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        low, high = bounds if bounds is not None else shapes.bounds()
        rect = screen_rect(low, high, world2cam, K, width, height)
        if rect is None:
            return
        rows, cols = rect
        pix = (np.arange(rows.start, rows.stop)[:, None] * width
               + np.arange(cols.start, cols.stop)[None, :]).ravel()
        t = intersect_ellipsoids(eye, dirs[pix], shapes)
        nearest = np.argmin(t, axis=0)
        t_min = t[nearest, np.arange(len(pix))]
        hit = np.isfinite(t_min)
        if track_id is not None:
            amodal[track_id] = (rect, hit.reshape(rows.stop - rows.start, cols.stop - cols.start))
        front = hit & (t_min < depth[pix])
        if not np.any(front):
            return
        which = pix[front]
        k = nearest[front]
        depth[which] = t_min[front]
        labels[which] = label
        # Animals: the index of the body part; plants: 0 trunk, 1 canopy (trees).
        part[which] = k
        normals[which] = ellipsoid_normals(eye + t_min[front, None] * dirs[which], shapes, k)

    for index, (shapes, low, high) in enumerate(vegetation.plants):
        draw(shapes, VEGETATION_BASE + index, None, (low, high))
    for animal, shapes in zip(animals, posed, strict=True):
        draw(shapes, ANIMAL_BASE + animal.track_id, animal.track_id)

    points = eye + np.where(np.isfinite(depth), depth, 0.0)[:, None] * dirs
    albedo = np.zeros((n_pix, 3), dtype=np.float32)
    sky = labels == LABEL_SKY
    up = dirs[sky, 2] / np.linalg.norm(dirs[sky], axis=1)
    mix = np.clip(up * 3, 0, 1)[:, None]
    albedo[sky] = _SKY_HORIZON * (1 - mix) + _SKY_ZENITH * mix
    ground = np.flatnonzero(labels == LABEL_GROUND)
    # Nearest texel of the repeating grass tile, 6 cm a texel; OpenCV wraps the tile.
    # remap wants maps under 32767 a side, so the texel list is folded into rows of 1024.
    n_ground = len(ground)
    texel = np.zeros((-(-n_ground // 1024) * 1024, 2), dtype=np.float32)
    texel[:n_ground] = points[ground, :2] / 0.06
    texel = texel.reshape(-1, 1024, 2)
    albedo[ground] = cv2.remap(look.grass, texel[..., 0], texel[..., 1], cv2.INTER_NEAREST,
                               borderMode=cv2.BORDER_WRAP).reshape(-1, 3)[:n_ground]
    slope_x, slope_y = ground_slope[ground, 0], ground_slope[ground, 1]
    for index, kind in enumerate(vegetation.kind):
        sel = np.flatnonzero(labels == VEGETATION_BASE + index)
        if len(sel):
            albedo[sel] = _plant_colour(kind, part[sel], points[sel], look.seed + index)
    for animal in animals:
        sel = np.flatnonzero(labels == ANIMAL_BASE + animal.track_id)
        if len(sel):
            p_body = (points[sel] - animal.position[frame]) @ animal.body2world[frame]
            albedo[sel] = _animal_colour(animal, part[sel], p_body)

    lambert = normals @ look.sun
    sun = look.sun
    lambert[ground] = (sun[2] - slope_x * sun[0] - slope_y * sun[1]) / np.sqrt(
        1 + slope_x * slope_x + slope_y * slope_y)
    # Sky has shade 1 and no haze, without masking the whole image.
    shade = np.where(sky, 1.0, 0.42 + 0.58 * np.clip(lambert, 0, 1)).astype(np.float32)
    distance = np.where(np.isfinite(depth), depth, 0.0) * ray_length
    haze = (1 - np.exp(-distance / 1500.0)).astype(np.float32)[:, None]
    colour = albedo * shade[:, None] * (1 - haze) + _HAZE * haze
    rgb = colour.reshape(height, width, 3) * 255.0
    if noise_rng is not None:
        # Sensor noise: a window of a fixed noise field at a random offset, far cheaper
        # than fresh Gaussian samples and just as grainy to the eye.
        field = _noise_field()
        if height <= field.shape[0] and width <= field.shape[1]:
            dy = int(noise_rng.integers(0, field.shape[0] - height + 1))
            dx = int(noise_rng.integers(0, field.shape[1] - width + 1))
            rgb = rgb + field[dy:dy + height, dx:dx + width]
        else:
            rgb = rgb + noise_rng.normal(0.0, 2.0, rgb.shape)
    rgb = np.clip(rgb + 0.5, 0, 255).astype(np.uint8)
    return RenderedFrame(
        depth=depth2d.astype(np.float32),
        labels=labels2d,
        rgb=rgb,
        normals=normals.reshape(height, width, 3).astype(np.float32),
        amodal=amodal,
    )
