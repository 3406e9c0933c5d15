"""Render simulated frames with their ground truth, for the simulator's tests."""

from __future__ import annotations

from dataclasses import dataclass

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
