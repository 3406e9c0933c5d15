"""Write a simulated flight to a folder: what a drone gives, and what only a simulator can.

```
OUT/
  video.mp4  video.SRT  scene.json
  ground_truth/  cameras, animals, masks, faces, occlusions, vegetation, detections,
                 reconstruction (.parquet), depth/, instances/, README.md
  cut3r/         the emulated reconstruction in CUT3R's demo layout
  gsam2/         the emulated segmentation in Grounded-SAM-2's results layout
```

The folder is built beside its destination and renamed into place at the end, so a
failed run leaves nothing half-written. Same scene and options, same bytes.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import zlib
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from wildlift.errors import InputError
from wildlift.io import gsam2
from wildlift.io.cut3r import FRAME_NAME, write_frame
from wildlift.sim.emulate import (
    ReconstructionEmulator,
    ReconstructionSettings,
    SegmentationEmulator,
    SegmentationSettings,
    settings_dict,
)
from wildlift.sim.render import render
from wildlift.sim.scenarios import Scene, build_scene
from wildlift.sim.telemetry import Telemetry, flight_telemetry, srt_text
from wildlift.sim.truth import TruthRows, add_row, frame_truth, table_schema, tables_readme

SIM_VERSION = 1
FOURCC = "mp4v"  # MPEG-4 Part 2: in every OpenCV build's FFmpeg, decodable everywhere


@dataclass(frozen=True)
class SimOptions:
    """What to write besides the video and telemetry."""

    dense: bool = True  # ground-truth depth and instance maps per frame
    reconstruction: ReconstructionSettings = field(default_factory=ReconstructionSettings)
    segmentation: SegmentationSettings = field(default_factory=SegmentationSettings)
    start_time: datetime = datetime(2023, 1, 15, 9, 30, 0)  # noqa: DTZ001 (DJI: local, no zone)


@dataclass(frozen=True)
class SimSummary:
    out_dir: Path
    scenario: str
    seed: int
    frames: int
    width: int
    height: int
    fps: float
    animals: int
    species: dict[str, int]
    frames_with_animals: int
    detections: int
    reconstruction: str
    seconds: float

    def line(self) -> str:
        species = ", ".join(f"{n} {s}" for s, n in sorted(self.species.items()))
        return (f"{self.out_dir}: {self.scenario} seed {self.seed}, {self.frames} frames "
                f"{self.width}x{self.height} at {self.fps:g} fps, {self.animals} animals "
                f"({species}), visible in {self.frames_with_animals} frames, "
                f"{self.detections} emulated detections, {self.reconstruction} "
                f"reconstruction, {self.seconds:.1f} s")


def _stream(scene: Scene, name: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([scene.seed, zlib.crc32(name.encode()),
                                                         zlib.crc32(scene.scenario.encode())]))


def _write_table(path: Path, columns: dict[str, list], schema: pa.Schema) -> None:
    data = {f.name: columns.get(f.name, []) for f in schema}
    pq.write_table(pa.table(data, schema=schema), path)


def _telemetry(scene: Scene) -> Telemetry:
    """The flight's telemetry; the drone takes off from the scene origin."""
    flight = scene.flight
    takeoff = float(scene.terrain.height(np.asarray(0.0), np.asarray(0.0)))
    return flight_telemetry(flight.eye, flight.gimbal, flight.zoom, flight.times,
                            home=scene.home, takeoff_ground_z=takeoff)


def _camera_rows(scene: Scene, telemetry: Telemetry) -> dict[str, list]:
    flight = scene.flight
    return {
        "frame": list(range(flight.n_frames)),
        "t": flight.times.tolist(),
        "cam2world": [m.ravel().tolist() for m in flight.cam2world],
        "K": [k.ravel().tolist() for k in flight.K],
        "gimbal_yaw": flight.gimbal[:, 0].tolist(),
        "gimbal_pitch": flight.gimbal[:, 1].tolist(),
        "gimbal_roll": flight.gimbal[:, 2].tolist(),
        "focal_mm": flight.focal_mm.tolist(),
        "zoom": flight.zoom.tolist(),
        "lat": telemetry.lat.tolist(),
        "lon": telemetry.lon.tolist(),
        "rel_alt": telemetry.rel_alt.tolist(),
        "abs_alt": telemetry.abs_alt.tolist(),
    }


def _prepare(out_dir: Path) -> Path:
    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise InputError(f"{out_dir}: exists and is not an empty folder; choose a new one")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    work = out_dir.parent / f".{out_dir.name}.partial-{os.getpid()}"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir()
    return work


def write_scene(scene: Scene, out_dir: Path, options: SimOptions | None = None) -> SimSummary:
    """Render ``scene`` and write everything into ``out_dir`` (new or empty)."""
    options = options or SimOptions()
    started = time.perf_counter()
    out_dir = Path(out_dir)
    work = _prepare(out_dir)
    try:
        summary = _write(scene, work, options)
        if out_dir.exists():
            out_dir.rmdir()
        os.replace(work, out_dir)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return SimSummary(**{**summary, "out_dir": out_dir,
                         "seconds": time.perf_counter() - started})


def _write(scene: Scene, work: Path, options: SimOptions) -> dict:
    flight = scene.flight
    width, height = flight.width, flight.height
    truth_dir = work / "ground_truth"
    truth_dir.mkdir()
    if options.dense:
        (truth_dir / "depth").mkdir()
        (truth_dir / "instances").mkdir()
    seg_dir = work / "gsam2"
    seg_dir.mkdir()
    recon = ReconstructionEmulator(options.reconstruction, _stream(scene, "reconstruction"),
                                   cam2world=flight.cam2world, K=flight.K, width=width,
                                   height=height)
    segmenter = SegmentationEmulator(options.segmentation, _stream(scene, "segmentation"))
    noise = _stream(scene, "sensor")
    class_of = {a.track_id: a.species for a in scene.animals}

    video = cv2.VideoWriter(str(work / "video.mp4"), cv2.VideoWriter_fourcc(*FOURCC),
                            float(scene.fps), (width, height))
    if not video.isOpened():
        raise InputError(f"OpenCV cannot write {FOURCC} video here")
    rows = TruthRows()
    detections: dict[str, list] = {}
    n_detections = 0
    frames_with_animals = 0
    try:
        for f in range(flight.n_frames):
            posed = [a.parts_world(f) for a in scene.animals]
            frame = render(cam2world=flight.cam2world[f], K=flight.K[f], width=width,
                           height=height, terrain=scene.terrain, vegetation=scene.vegetation,
                           animals=list(scene.animals), posed=posed, frame=f, look=scene.look,
                           noise_rng=noise)
            video.write(cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
            visible = frame_truth(scene, f, frame, posed, rows)
            frames_with_animals += any(v > 0 for v in visible.values())
            name = FRAME_NAME.format(f)
            if options.dense:
                np.save(truth_dir / "depth" / f"{name}.npy", frame.depth)
                cv2.imwrite(str(truth_dir / "instances" / f"{name}.png"),
                            frame.labels.astype(np.uint16))
            view, _ = recon.frame(f, frame.depth)
            write_frame(work / "cut3r", f, view, recon.layout.to_model_image(frame.rgb))
            emulated = segmenter.frame(frame.labels, visible, class_of)
            gsam2.write_results(
                seg_dir / gsam2.results_name(name),
                gsam2.FrameResults(f"frames/{name}.jpg", width, height,
                                   tuple(e.detection for e in emulated)))
            for index, e in enumerate(emulated):
                add_row(detections, frame=f, det_index=index, kind=e.kind,
                               track_ids=list(e.track_ids), class_name=e.detection.class_name,
                               score=e.detection.score)
            n_detections += len(emulated)
    finally:
        video.release()

    for name in ("animals", "masks", "faces", "parts", "occlusions"):
        _write_table(truth_dir / f"{name}.parquet", getattr(rows, name), table_schema(name))
    telemetry = _telemetry(scene)
    _write_table(truth_dir / "cameras.parquet", _camera_rows(scene, telemetry),
                 table_schema("cameras"))
    _write_table(truth_dir / "detections.parquet", detections, pa.schema([
        ("frame", pa.int64()), ("det_index", pa.int64()), ("kind", pa.string()),
        ("track_ids", pa.list_(pa.int64())), ("class_name", pa.string()),
        ("score", pa.float64())]))
    veg = scene.vegetation
    _write_table(truth_dir / "vegetation.parquet", {
        "plant": list(range(len(veg.kind))), "kind": list(veg.kind),
        "x": veg.position[:, 0].tolist(), "y": veg.position[:, 1].tolist(),
        "z": veg.position[:, 2].tolist(), "height": veg.height.tolist(),
        "radius": veg.radius.tolist()}, pa.schema([
            ("plant", pa.int64()), ("kind", pa.string()), ("x", pa.float64()),
            ("y", pa.float64()), ("z", pa.float64()), ("height", pa.float64()),
            ("radius", pa.float64())]))
    truth = recon.truth()
    field = truth.depth_field
    _write_table(truth_dir / "reconstruction.parquet", {
        "frame": list(range(flight.n_frames)), "scale": truth.scale.tolist(),
        "recon_from_world": [m.ravel().tolist() for m in truth.recon_from_world],
        "field_rows": [0 if field is None else field.shape[1]] * flight.n_frames,
        "field_cols": [0 if field is None else field.shape[2]] * flight.n_frames,
        "depth_field": ([f.ravel().tolist() for f in field] if field is not None
                        else [[]] * flight.n_frames)},
        pa.schema([("frame", pa.int64()), ("scale", pa.float64()),
                   ("recon_from_world", pa.list_(pa.float64(), 16)),
                   ("field_rows", pa.int64()), ("field_cols", pa.int64()),
                   ("depth_field", pa.list_(pa.float64()))]))
    (truth_dir / "README.md").write_text(tables_readme() + _extra_readme(), encoding="utf-8")

    (work / "video.SRT").write_text(srt_text(telemetry, scene.fps, options.start_time),
                                    encoding="utf-8")
    species: dict[str, int] = {}
    for a in scene.animals:
        species[a.species] = species.get(a.species, 0) + 1
    document = {
        "simulator_version": SIM_VERSION,
        "scenario": scene.scenario, "seed": scene.seed, "frames": flight.n_frames,
        "fps": scene.fps, "width": width, "height": height,
        "home": {"lat": scene.home[0], "lon": scene.home[1], "ground_msl": scene.home[2]},
        "start_time": options.start_time.isoformat(),
        "animals": [{"track_id": a.track_id, "species": a.species, "scale": a.scale}
                    for a in scene.animals],
        "sun": scene.look.sun.tolist(),
        "reconstruction": {**settings_dict(options.reconstruction),
                           "drawn_scale": float(truth.scale[0]),
                           "drawn_focal_error": truth.focal_error,
                           "model_image": list(recon.layout.model)},
        "segmentation": settings_dict(options.segmentation),
        "dense": options.dense,
    }
    (work / "scene.json").write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    return {
        "scenario": scene.scenario, "seed": scene.seed, "frames": flight.n_frames,
        "width": width, "height": height, "fps": scene.fps, "animals": len(scene.animals),
        "species": species, "frames_with_animals": frames_with_animals,
        "detections": n_detections, "reconstruction": options.reconstruction.preset,
    }


def _extra_readme() -> str:
    return "\n".join([
        "## vegetation.parquet", "",
        "One row per plant: plant (index), kind (tree or bush), x, y, z (base, metres), "
        "height, radius (canopy).", "",
        "## detections.parquet", "",
        "One row per emulated Grounded-SAM-2 detection (gsam2/): frame, det_index (order in "
        "the frame's file), kind (true, merged, false_positive), track_ids (the animals it "
        "covers), class_name, score.", "",
        "## reconstruction.parquet", "",
        "What the emulated CUT3R output (cut3r/) did, per frame: scale (reconstruction "
        "units per metre of depth) and recon_from_world (4x4 row-major similarity from "
        "world to that frame's reconstruction, drift included); depth_field, the "
        "frame-wide log-depth field on a field_rows x field_cols grid (row-major; node "
        "(i, j) at model pixel ((j - 1) * 32, (i - 1) * 32); empty when the preset has "
        "none). scene.json's reconstruction holds the preset and its settings.", "",
    ])


def simulate(out_dir: Path, scenario: str = "mixed", seed: int = 0, *,
             frames: int | None = None, size: tuple[int, int] | None = None,
             fps: float | None = None, options: SimOptions | None = None) -> SimSummary:
    """Build the named scenario and write it to ``out_dir``."""
    scene = build_scene(scenario, seed, frames=frames, fps=fps, size=size)
    return write_scene(scene, out_dir, options)



