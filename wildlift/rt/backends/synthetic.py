"""Backends that run the simulator's emulators on a simulated flight's ground truth.

They read a folder written by ``wildlift sim`` (with its dense ground truth) and degrade
the exact depth and instance maps as `wildlift.sim.emulate` documents, with settings and
a seed of their own: the same flight can be reconstructed or segmented many ways without
rendering it again. Frames are matched by their index in the video file.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow.parquet as pq

from wildlift.errors import InputError
from wildlift.io.cut3r import FRAME_NAME
from wildlift.rt.types import FrameDetections, Reconstruction, VideoFrame
from wildlift.sim.emulate import (
    ReconstructionEmulator,
    ReconstructionSettings,
    SegmentationEmulator,
    SegmentationSettings,
    scene_reconstruction,
    settings_dict,
)


def _scene(folder: Path) -> dict[str, Any]:
    folder = Path(folder)
    try:
        document = json.loads((folder / "scene.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        raise InputError(f"{folder}: not a simulated flight (no readable scene.json)") from None
    if not document.get("dense", False):
        raise InputError(f"{folder}: the flight has no dense ground truth; simulate it "
                         "without --no-dense")
    return document


class SyntheticReconstruction:
    """The reconstruction emulator on ``ground_truth/depth``, by default with the settings
    the flight was simulated with (its preset, from ``scene.json``)."""

    name = "synthetic"

    def __init__(self, folder: Path, settings: ReconstructionSettings | None = None,
                 seed: int = 0) -> None:
        self.folder = Path(folder)
        self.scene = _scene(self.folder)
        self.settings = settings or scene_reconstruction(self.scene)
        self.seed = seed

    def describe(self) -> dict[str, Any]:
        return {"input": str(self.folder), "seed": self.seed,
                "settings": settings_dict(self.settings)}

    def reconstruct(self, frames: Iterable[VideoFrame]) -> Iterator[Reconstruction]:
        cameras = pq.read_table(self.folder / "ground_truth" / "cameras.parquet").to_pydict()
        cam2world = np.array(cameras["cam2world"], dtype=float).reshape(-1, 4, 4)
        K = np.array(cameras["K"], dtype=float).reshape(-1, 3, 3)
        emulator = ReconstructionEmulator(
            self.settings, np.random.default_rng(self.seed), cam2world=cam2world, K=K,
            width=self.scene["width"], height=self.scene["height"])
        for frame in frames:
            name = FRAME_NAME.format(frame.source_frame)
            path = self.folder / "ground_truth" / "depth" / f"{name}.npy"
            if not path.is_file():
                raise InputError(f"{path}: missing ground-truth depth for frame {frame.frame}")
            view, _ = emulator.frame(frame.source_frame, np.load(path))
            yield Reconstruction(frame.frame, view.depth, view.conf, view.cam2world, view.K,
                                 emulator.layout)


class SyntheticSegmentation:
    """The segmentation emulator on ``ground_truth/instances``."""

    name = "synthetic"

    def __init__(self, folder: Path, settings: SegmentationSettings | None = None,
                 seed: int = 0) -> None:
        self.folder = Path(folder)
        self.scene = _scene(self.folder)
        self.settings = settings or SegmentationSettings()
        self.seed = seed

    def describe(self) -> dict[str, Any]:
        return {"input": str(self.folder), "seed": self.seed,
                "settings": settings_dict(self.settings)}

    def segment(self, frames: Iterable[VideoFrame], prompt: Sequence[str]
                ) -> Iterator[FrameDetections]:
        settings = dataclasses.replace(self.settings, prompt=tuple(prompt) or None)
        emulator = SegmentationEmulator(settings, np.random.default_rng(self.seed))
        class_of = {a["track_id"]: a["species"] for a in self.scene["animals"]}
        animals = pq.read_table(self.folder / "ground_truth" / "animals.parquet",
                                columns=["frame", "track_id", "visible_fraction"]).to_pydict()
        visible: dict[int, dict[int, float]] = {}
        for f, tid, v in zip(animals["frame"], animals["track_id"], animals["visible_fraction"],
                             strict=True):
            visible.setdefault(f, {})[tid] = v
        for frame in frames:
            name = FRAME_NAME.format(frame.source_frame)
            path = self.folder / "ground_truth" / "instances" / f"{name}.png"
            labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if labels is None:
                raise InputError(f"{path}: missing instance map for frame {frame.frame}")
            found = emulator.frame(labels.astype(np.int32), visible.get(frame.source_frame, {}),
                                   class_of)
            yield FrameDetections(frame.frame, tuple(e.detection for e in found))
