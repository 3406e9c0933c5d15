"""Render simulated frames with their ground truth, for the simulator's tests."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from wildlift.annotate.service import FitResult
from wildlift.rt.track import TrackerConfig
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


def fitted_store(flight: Path, store: Path, video_id: str,
                 tracker: TrackerConfig | None = None, *, telemetry: bool = True) -> FitResult:
    """A new store at ``store`` holding the simulated ``flight`` through ingest (with its
    SRT unless not ``telemetry``), the synthetic reconstruction and segmentation (seed 0),
    tracking (``tracker``, default the defaults) and the box fit (returned): what the
    annotation, viewpoint and exporter tests start from."""
    from wildlift import service as store_service
    from wildlift.annotate.service import fit_video
    from wildlift.rt import service
    from wildlift.rt.backends import reconstruction_backend, segmentation_backend

    store_service.init_store(store)
    species = sorted({a["species"] for a in
                      json.loads((flight / "scene.json").read_text())["animals"]})
    service.ingest(store, flight / "video.mp4",
                   telemetry=flight / "video.SRT" if telemetry else None,
                   prompt=species, video_id=video_id)
    service.reconstruct(store, video_id, reconstruction_backend("synthetic", input_dir=flight))
    service.segment(store, video_id, segmentation_backend("synthetic", input_dir=flight))
    service.track_video(store, video_id, tracker_config=tracker)
    return fit_video(store, video_id)
