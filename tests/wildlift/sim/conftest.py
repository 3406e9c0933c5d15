from __future__ import annotations

from dataclasses import dataclass

import pytest

from wildlift.sim import build_scene
from wildlift.sim.render import RenderedFrame, render
from wildlift.sim.scenarios import Scene
from wildlift.sim.scene import Ellipsoids
from wildlift.sim.truth import TruthRows, frame_truth


@dataclass
class Rendered:
    scene: Scene
    frames: dict[int, RenderedFrame]
    posed: dict[int, list[Ellipsoids]]
    truth: TruthRows


def render_frames(scene: Scene, frames: list[int]) -> Rendered:
    out = Rendered(scene, {}, {}, TruthRows())
    flight = scene.flight
    for f in frames:
        posed = [a.parts_world(f) for a in scene.animals]
        out.frames[f] = render(cam2world=flight.cam2world[f], K=flight.K[f], width=flight.width,
                               height=flight.height, terrain=scene.terrain,
                               vegetation=scene.vegetation, animals=list(scene.animals),
                               posed=posed, frame=f, look=scene.look)
        out.posed[f] = posed
        frame_truth(scene, f, out.frames[f], posed, out.truth)
    return out


@pytest.fixture(scope="session")
def mixed_frames() -> Rendered:
    """A few frames of the seven-animal scene at a small size, with their ground truth."""
    scene = build_scene("mixed", 0, size=(240, 136))
    return render_frames(scene, [0, 40, 90, 150, 199])


@pytest.fixture(scope="session")
def elephant_frames() -> Rendered:
    """Low-altitude frames: horizon, sky and overlapping animals."""
    scene = build_scene("elephant-group", 0, size=(240, 136))
    return render_frames(scene, [0, 75, 149])
