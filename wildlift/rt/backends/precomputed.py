"""Backends that read what a model already wrote: a CUT3R demo output folder and a folder
of Grounded-SAM-2 results JSON.

Which file belongs to which frame: CUT3R numbers its views from 0 in the order it was
given frames, and Grounded-SAM-2 names each file after its image. ``index`` says what
those numbers count: ``"frame"`` (the frames WildLIFT sampled, in order: run the model
on exactly those) or ``"source_frame"`` (every frame of the video file).

Grounded-SAM-2's ``score`` is SAM 2's predicted IoU of the mask, not Grounding DINO's
box confidence (its demos write the former); it is passed through unchanged.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, Literal

from wildlift.errors import InputError
from wildlift.io import cut3r, gsam2
from wildlift.rt.types import FrameDetections, Reconstruction, VideoFrame

Index = Literal["frame", "source_frame"]


def _number(frame: VideoFrame, index: Index) -> int:
    return frame.frame if index == "frame" else frame.source_frame


class PrecomputedReconstruction:
    """Reads ``camera/<f>.npz``, ``depth/<f>.npy`` and ``conf/<f>.npy``."""

    name = "precomputed"

    def __init__(self, folder: Path, *, index: Index = "frame", size: int = 512) -> None:
        self.folder = Path(folder)
        self.index = index
        self.size = size
        self.available = set(cut3r.frame_indices(self.folder))
        if not self.available:
            raise InputError(f"{self.folder}: the CUT3R folder has no views")

    def describe(self) -> dict[str, Any]:
        return {"input": str(self.folder), "index": self.index, "size": self.size}

    def reconstruct(self, frames: Iterable[VideoFrame]) -> Iterator[Reconstruction]:
        layout = None
        for frame in frames:
            number = _number(frame, self.index)
            if number not in self.available:
                raise InputError(f"{self.folder}: no view {number:06d} for frame {frame.frame}")
            view = cut3r.read_frame(self.folder, number)
            if layout is None:
                h, w = frame.rgb.shape[:2]
                layout = cut3r.Cut3rLayout.for_frame(w, h, self.size)
            if view.depth.shape != (layout.model[1], layout.model[0]):
                raise InputError(
                    f"{self.folder}: view {number:06d} is {view.depth.shape[1]}x"
                    f"{view.depth.shape[0]}, but CUT3R makes {layout.model[0]}x"
                    f"{layout.model[1]} of a {layout.width}x{layout.height} frame")
            yield Reconstruction(frame.frame, view.depth, view.conf, view.cam2world, view.K,
                                 layout)


class PrecomputedSegmentation:
    """Reads ``<image stem>_results.json`` files; the last number in a stem is the frame."""

    name = "precomputed"

    def __init__(self, folder: Path, *, index: Index = "frame") -> None:
        self.folder = Path(folder)
        self.index = index
        self.files = dict(gsam2.result_files(self.folder))
        if not self.files:
            raise InputError(f"{self.folder}: no *_results.json files")

    def describe(self) -> dict[str, Any]:
        return {"input": str(self.folder), "index": self.index,
                "score": "SAM 2 predicted IoU, as Grounded-SAM-2 writes it"}

    def segment(self, frames: Iterable[VideoFrame], prompt: Sequence[str]
                ) -> Iterator[FrameDetections]:
        wanted = {name.lower() for name in prompt}
        for frame in frames:
            number = _number(frame, self.index)
            path = self.files.get(number)
            if path is None:
                # A model that found nothing may write no file: an empty frame, not an error.
                yield FrameDetections(frame.frame, ())
                continue
            results = gsam2.read_results(path)
            h, w = frame.rgb.shape[:2]
            if (results.width, results.height) != (w, h):
                raise InputError(f"{path}: results are {results.width}x{results.height}, the "
                                 f"video is {w}x{h}")
            kept = tuple(d for d in results.detections
                         if not wanted or d.class_name.lower() in wanted)
            yield FrameDetections(frame.frame, kept)
