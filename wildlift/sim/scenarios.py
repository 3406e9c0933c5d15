"""Named scenes that mirror the paper's evaluation sequences, and the benchmark suite.

Each scenario fixes the behaviour that makes its real counterpart hard (Supplementary
Table 1 and the species results): a solitary rhino under an orbit, a slow elephant group
seen from low altitude, a zebra herd the camera looks away from and back to, giraffes
that walk behind a thicket, zebras that cross within one body length, and a mixed
seven-animal scene. Numbers not fixed by the paper are named here.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from wildlift.errors import InputError
from wildlift.sim.drone import Flight, aim, bump, flyover, focal_pixels, follow, orbit, smooth
from wildlift.sim.render import Look
from wildlift.sim.scene import Animal, Path, Terrain, Vegetation, body_length, move_animal
from wildlift.sim.species import SPECIES

DEFAULT_SIZE = (512, 288)
HOME = (0.0295, 36.9040, 1780.0)  # lat, lon (degrees), ground MSL (m): the Ol Pejeta plains


@dataclass(frozen=True)
class Scene:
    """Everything the renderer and the ground truth need for one flight."""

    scenario: str
    seed: int
    fps: float
    terrain: Terrain
    vegetation: Vegetation
    animals: tuple[Animal, ...]
    flight: Flight
    look: Look
    home: tuple[float, float, float] = HOME

    @property
    def n_frames(self) -> int:
        return self.flight.n_frames

    @property
    def size(self) -> tuple[int, int]:
        return self.flight.width, self.flight.height


@dataclass(frozen=True)
class Context:
    """What a scenario builder is given."""

    rng: np.random.Generator
    times: np.ndarray  # (F,) seconds
    terrain: Terrain
    width: int
    height: int

    @property
    def duration(self) -> float:
        return float(self.times[-1]) if len(self.times) else 0.0

    def ground(self, xy: np.ndarray) -> np.ndarray:
        return self.terrain.height(xy[..., 0], xy[..., 1])

    def hfov(self, zoom: float) -> float:
        """Horizontal field of view (degrees) at ``zoom`` of the 24 mm-equivalent lens."""
        f = focal_pixels(24.0 * zoom, self.width, self.height)
        return float(np.degrees(2 * np.arctan(self.width / 2 / f)))


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    frames: int
    fps: float
    build: Callable[[Context], tuple[list[Animal], list, Flight]] = field(repr=False)


# --- motion helpers ----------------------------------------------------------------------


def wander(rng: np.random.Generator, start: tuple[float, float], heading: float, speed: float,
           duration: float, *, turn: float = 0.35, stops: tuple[tuple[float, float], ...] = (),
           step: float = 2.0) -> Path:
    """A walk from ``start`` with heading changes of ``turn`` rad (std) every ``step`` s,
    standing still during each ``(start_s, length_s)`` of ``stops``."""
    times, points = [0.0], [np.asarray(start, dtype=float)]
    t, position = 0.0, np.asarray(start, dtype=float)
    events = sorted(stops)
    horizon = duration + 2 * step
    while t < horizon:
        stop = next((s for s in events if t <= s[0] < t + step), None)
        if stop is not None:
            walk = stop[0] - t
            position = position + walk * speed * np.array([np.cos(heading), np.sin(heading)])
            times += [stop[0], stop[0] + stop[1]]
            points += [position, position.copy()]
            t = stop[0] + stop[1]
            continue
        heading += rng.normal(0, turn)
        t += step
        position = position + step * speed * np.array([np.cos(heading), np.sin(heading)])
        times.append(t)
        points.append(position)
    return Path(np.asarray(times), np.asarray(points))


def through(points: list[tuple[float, float, float]]) -> Path:
    """A path through explicit ``(t, x, y)`` waypoints."""
    arr = np.asarray(points, dtype=float)
    return Path(arr[:, 0], arr[:, 1:])


def _animals(ctx: Context, specs: list[tuple[str, Path, float]]) -> list[Animal]:
    return [
        move_animal(track_id=i + 1, species=species, path=path, times=ctx.times,
                    terrain=ctx.terrain, rng=ctx.rng, scale=scale)
        for i, (species, path, scale) in enumerate(specs)
    ]


def _centroid(animals: list[Animal], times: np.ndarray, tau: float) -> np.ndarray:
    """The smoothed centre (F, 3) of the animals, at mid body height."""
    c = np.mean([a.position for a in animals], axis=0)
    c[:, 2] += 1.0
    return smooth(c, times, tau)


def _scatter(ctx: Context, n: int, kind: str, center: tuple[float, float], radius: float,
             keep_clear: list[tuple[float, float, float]] = ()) -> list:
    """``n`` plants around ``center`` within ``radius``, away from (x, y, r) discs."""
    plants = []
    tries = 0
    while len(plants) < n and tries < 50 * n:
        tries += 1
        r = radius * np.sqrt(ctx.rng.uniform(0.05, 1))
        a = ctx.rng.uniform(0, 2 * np.pi)
        x, y = center[0] + r * np.cos(a), center[1] + r * np.sin(a)
        if any(np.hypot(x - cx, y - cy) < cr for cx, cy, cr in keep_clear):
            continue
        if kind == "tree":
            plants.append(("tree", x, y, ctx.rng.uniform(5.0, 8.0), ctx.rng.uniform(2.0, 3.5)))
        else:
            plants.append(("bush", x, y, ctx.rng.uniform(0.8, 1.8), ctx.rng.uniform(0.8, 1.6)))
    return plants


def _hover(ctx: Context, eye_xy: tuple[float, float], altitude: float, target: np.ndarray,
           zoom: np.ndarray, yaw_offset: np.ndarray | float = 0.0, lag: float = 2.5) -> Flight:
    eye = np.tile([eye_xy[0], eye_xy[1], 0.0], (len(ctx.times), 1))
    eye[:, 2] = ctx.ground(np.asarray(eye_xy)) + altitude
    yaw, pitch = aim(eye, smooth(target, ctx.times, lag))
    return Flight.build(eye=eye, yaw=yaw + yaw_offset, pitch=pitch,
                        roll=np.zeros(len(ctx.times)), zoom=zoom, times=ctx.times,
                        width=ctx.width, height=ctx.height)


# --- the scenarios -----------------------------------------------------------------------


def _rhino_solo(ctx: Context):
    d = ctx.duration
    path = wander(ctx.rng, (-4.0, -2.0), ctx.rng.uniform(0, 2 * np.pi), 0.6, d,
                  stops=((0.4 * d, 0.2 * d),))
    animals = _animals(ctx, [("rhino", path, ctx.rng.uniform(0.95, 1.05))])
    plants = _scatter(ctx, 8, "bush", (0, 0), 45, [(0, 0, 15)])
    plants += _scatter(ctx, 4, "tree", (0, 0), 60, [(0, 0, 25)])
    target = _centroid(animals, ctx.times, 2.0)
    n = len(ctx.times)
    eye = orbit(target, ctx.times, radius=30.0, altitude=22.0, period=120.0,
                start_angle=ctx.rng.uniform(0, 2 * np.pi), ground_z=target[:, 2] - 1.0)
    yaw, pitch = aim(eye, target)
    flight = Flight.build(eye=eye, yaw=yaw, pitch=pitch, roll=np.zeros(n),
                          zoom=np.full(n, 3.0), times=ctx.times, width=ctx.width,
                          height=ctx.height)
    return animals, plants, flight


def _elephant_group(ctx: Context):
    d = ctx.duration
    heading = ctx.rng.normal(0, 0.1)
    direction = np.array([np.cos(heading), np.sin(heading)])
    side = np.array([-direction[1], direction[0]])
    speed = 0.9
    specs = []
    # Two adults in a column, each with a young one walking at its side towards the
    # camera: seen from the side at low altitude they overlap in the image.
    for back, lateral, scale in ((0.0, 0.0, 1.0), (8.0, 0.8, 0.95), (1.0, -2.9, 0.8),
                                 (8.5, -2.4, 0.55)):
        start = -direction * (back + 12.0) + side * lateral
        end = start + direction * speed * (d + 4)
        mid = (start + end) / 2 + side * ctx.rng.normal(0, 0.6)
        path = through([(0.0, *start), ((d + 4) / 2, *mid), (d + 4, *end)])
        specs.append(("elephant", path, scale * ctx.rng.uniform(0.97, 1.03)))
    animals = _animals(ctx, specs)
    plants = _scatter(ctx, 6, "tree", tuple(side * 30), 25)
    plants += _scatter(ctx, 6, "bush", (0, 0), 40, [(0, 0, 14)])
    target = _centroid(animals, ctx.times, 3.0)
    eye_xy = tuple(-side * 55.0)
    n = len(ctx.times)
    return animals, plants, _hover(ctx, eye_xy, 6.0, target, np.full(n, 2.5))


def _zebra_herd(ctx: Context):
    d = ctx.duration
    heading = ctx.rng.uniform(0, 2 * np.pi)
    direction = np.array([np.cos(heading), np.sin(heading)])
    side = np.array([-direction[1], direction[0]])
    speed = 1.2
    grid = [(0, 0), (3, 2.5), (3, -2.5), (6, 0.5), (-3, 2), (-3.5, -2.2), (7, -4.0)]
    specs = []
    for k, (back, lateral) in enumerate(grid):
        pts = []
        jitter = ctx.rng.normal(0, 0.4, 2)
        for t in np.linspace(0, d + 4, 7):
            lat = lateral
            lon = back
            if k in (1, 2):
                # Two neighbours swap sides, passing within one body length of each other.
                mix = np.clip((t - 0.3 * d) / (0.3 * d), 0, 1)
                lat = lateral * (1 - 2 * mix)
                lon = back + (1.2 if k == 1 else -1.2)
            drift = ctx.rng.normal(0, 0.3, 2)
            p = direction * (speed * t - lon) + side * lat + jitter + drift
            pts.append((t, *p))
        specs.append(("zebra", through(pts), ctx.rng.uniform(0.92, 1.05)))
    animals = _animals(ctx, specs)
    target = _centroid(animals, ctx.times, 2.0)
    n = len(ctx.times)
    bearing = heading + np.pi + ctx.rng.uniform(-0.6, 0.6)
    eye = follow(target, ctx.times, distance=45.0, altitude=30.0, bearing=bearing,
                 ground_z=target[:, 2] - 1.0)
    yaw, pitch = aim(eye, target)
    zoom = np.full(n, 3.5)
    # The pilot looks away and back: the whole herd leaves the frame and re-enters.
    look_away = bump(ctx.times, 0.3 * d, 0.12 * d, 0.16 * d, 1.2 * ctx.hfov(3.5))
    flight = Flight.build(eye=eye, yaw=yaw + look_away, pitch=pitch, roll=np.zeros(n),
                          zoom=zoom, times=ctx.times, width=ctx.width, height=ctx.height)
    plants = _scatter(ctx, 10, "bush", tuple(direction * speed * d / 2), 60)
    return animals, plants, flight


def _giraffe_trees(ctx: Context):
    d = ctx.duration
    speed = 1.4
    specs = []
    for k in range(3):
        start = (-13.0 - 5.0 * k, ctx.rng.normal(0, 0.3))
        end = (start[0] + speed * (d + 4), start[1] + ctx.rng.normal(0, 0.5))
        specs.append(("giraffe", through([(0.0, *start), (d + 4, *end)]),
                      ctx.rng.uniform(0.95, 1.05)))
    animals = _animals(ctx, specs)
    # A thicket between the camera (south) and the giraffes' path: two umbrella canopies
    # over dense bushes, wide enough to hide a walking giraffe for 30-80 frames.
    plants = []
    for x in (-3.5, 0.5):
        plants.append(("tree", x + ctx.rng.normal(0, 0.2), -6.5 + ctx.rng.normal(0, 0.2),
                       ctx.rng.uniform(7.5, 8.5), ctx.rng.uniform(2.6, 2.9)))
    for x in np.linspace(-4.5, 1.5, 4):
        plants.append(("bush", x + ctx.rng.normal(0, 0.2), -6.0, ctx.rng.uniform(3.6, 4.2),
                       ctx.rng.uniform(1.6, 1.9)))
    plants += _scatter(ctx, 6, "tree", (0, 25), 30, [(0, 0, 10)])
    target = _centroid(animals, ctx.times, 4.0)
    target[:, 2] += 1.5
    n = len(ctx.times)
    return animals, plants, _hover(ctx, (0.0, -85.0), 28.0, target, np.full(n, 3.5), lag=4.0)


def _zebra_crossing(ctx: Context):
    d = ctx.duration
    meet = 0.5 * d
    speed = 1.3
    specs = [
        # Shoulder to shoulder: lanes 0.7 m apart, so the masks merge as they pass.
        ("zebra", through([(0.0, -speed * meet, 0.35), (d + 2, speed * (d + 2 - meet), 0.35)]),
         1.0),
        ("zebra", through([(0.0, speed * meet, -0.35),
                           (d + 2, -speed * (d + 2 - meet), -0.35)]), 0.97),
        ("zebra", wander(ctx.rng, (3.0, 6.0), ctx.rng.uniform(0, 2 * np.pi), 0.4, d,
                         stops=((0.2 * d, 0.5 * d),)), 1.03),
    ]
    animals = _animals(ctx, specs)
    plants = _scatter(ctx, 6, "bush", (0, 0), 35, [(0, 0, 10)])
    n = len(ctx.times)
    # The drone flies north towards the crossing with the gimbal fixed at -30 degrees.
    eye = flyover(ctx.times, start=np.array([0.0, -42.0]), end=np.array([0.0, -22.0]),
                  altitude=15.0)
    eye[:, 2] += ctx.ground(eye[:, :2])
    flight = Flight.build(eye=eye, yaw=np.zeros(n), pitch=np.full(n, -30.0), roll=np.zeros(n),
                          zoom=np.full(n, 1.5), times=ctx.times, width=ctx.width,
                          height=ctx.height)
    return animals, plants, flight


def _mixed(ctx: Context):
    d = ctx.duration
    rng = ctx.rng
    specs = [
        ("rhino", wander(rng, (-12, -4), rng.uniform(0, 6.3), 0.6, d, stops=((0.5 * d, 0.3 * d),)),
         1.0),
        ("elephant", wander(rng, (10, 8), rng.uniform(0, 6.3), 0.8, d, turn=0.15), 1.0),
        ("elephant", wander(rng, (15, 12), rng.uniform(0, 6.3), 0.8, d, turn=0.15), 0.6),
        ("zebra", wander(rng, (-2, 10), 0.3, 1.2, d), 1.0),
        ("zebra", wander(rng, (-4, 12), 0.3, 1.2, d), 0.96),
        ("zebra", wander(rng, (0, 14), 0.3, 1.2, d, stops=((0.2 * d, 0.3 * d),)), 1.02),
        ("giraffe", wander(rng, (6, -10), rng.uniform(0, 6.3), 1.0, d, turn=0.2), 1.0),
    ]
    animals = _animals(ctx, specs)
    plants = _scatter(ctx, 8, "tree", (0, 0), 45, [(0, 0, 8)])
    plants += _scatter(ctx, 10, "bush", (0, 0), 45, [(0, 0, 6)])
    target = _centroid(animals, ctx.times, 3.0)
    # The pilot zooms in from 2x to 3x, and looks away and back half way through.
    zoom = 2.0 + np.clip(ctx.times / max(d, 1e-9), 0, 1)
    look_away = bump(ctx.times, 0.45 * d, 0.1 * d, 0.12 * d, 0.7 * ctx.hfov(2.5))
    return animals, plants, _hover(ctx, (-30.0, -38.0), 30.0, target, zoom, look_away)


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("rhino-solo", "one rhino walking and grazing, drone orbiting at 22 m", 120, 7.5,
                 _rhino_solo),
        Scenario("elephant-group",
                 "four elephants, two young at their mothers' sides, slow; low hover at 6 m",
                 150, 10.0, _elephant_group),
        Scenario("zebra-herd", "seven zebras, two swap sides; the camera looks away and back",
                 200, 15.0, _zebra_herd),
        Scenario("giraffe-trees", "three giraffes walk behind a thicket, hover at 28 m", 200,
                 10.0, _giraffe_trees),
        Scenario("zebra-crossing", "two zebras pass shoulder to shoulder, fly-over at 15 m",
                 90, 7.5, _zebra_crossing),
        Scenario("mixed", "seven animals of four species, zooming hover at 30 m with a look-away",
                 200, 10.0, _mixed),
    )
}


@dataclass(frozen=True)
class SuiteEntry:
    scenario: str
    seed: int
    frames: int


SUITE: tuple[SuiteEntry, ...] = tuple(
    SuiteEntry(name, seed, 200) for name in SCENARIOS for seed in (0, 1)
)
"""The benchmark: every scenario with two seeds at 200 frames."""


def build_scene(scenario: str, seed: int = 0, *, frames: int | None = None,
                fps: float | None = None, size: tuple[int, int] | None = None) -> Scene:
    """Build the named scenario. Same arguments, same scene."""
    spec = SCENARIOS.get(scenario)
    if spec is None:
        raise InputError(f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}")
    frames = spec.frames if frames is None else int(frames)
    fps = spec.fps if fps is None else float(fps)
    width, height = DEFAULT_SIZE if size is None else size
    if frames < 1:
        raise InputError(f"frames must be at least 1, got {frames}")
    if not 0.1 <= fps <= 120:
        raise InputError(f"fps must be between 0.1 and 120, got {fps}")
    if width < 16 or height < 16 or width > 8192 or height > 8192:
        raise InputError(f"image size must be 16..8192 pixels a side, got {width}x{height}")
    # One stream per component, so adding a plant does not reshuffle the animals.
    root = np.random.SeedSequence([seed, zlib.crc32(scenario.encode())])
    terrain_seq, world_seq, look_seq = root.spawn(3)
    terrain = Terrain.random(np.random.default_rng(terrain_seq))
    times = np.arange(frames) / fps
    ctx = Context(np.random.default_rng(world_seq), times, terrain, width, height)
    animals, plants, flight = spec.build(ctx)
    return Scene(
        scenario=scenario,
        seed=seed,
        fps=fps,
        terrain=terrain,
        vegetation=Vegetation.build(terrain, plants),
        animals=tuple(animals),
        flight=flight,
        look=Look.random(np.random.default_rng(look_seq)),
    )


def body_lengths() -> dict[str, float]:
    """Nose-to-tail length (m) of each species at scale 1."""
    return {name: body_length(name) for name in SPECIES}
