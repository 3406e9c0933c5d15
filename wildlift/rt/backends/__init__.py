"""Reconstruction and segmentation backends: precomputed folders, the simulator's
emulators, and the real models loaded from local paths."""

from __future__ import annotations

from pathlib import Path

from wildlift.errors import InputError
from wildlift.rt.types import ReconstructionBackend, SegmentationBackend


def _need(value: Path | None, option: str, backend: str) -> Path:
    if value is None:
        raise InputError(f"the {backend} backend needs {option}")
    return value


def reconstruction_backend(name: str, *, input_dir: Path | None = None, index: str = "frame",
                           cut3r_src: Path | None = None, checkpoint: Path | None = None,
                           seed: int = 0, trust_checkpoint: bool = False
                           ) -> ReconstructionBackend:
    """The named reconstruction backend, configured from CLI-style options."""
    if name == "precomputed":
        from wildlift.rt.backends.precomputed import PrecomputedReconstruction

        return PrecomputedReconstruction(_need(input_dir, "--input", name), index=index)
    if name == "synthetic":
        from wildlift.rt.backends.synthetic import SyntheticReconstruction

        return SyntheticReconstruction(_need(input_dir, "--input", name), seed=seed)
    if name == "cut3r":
        # Imported here: torch is optional and slow to import.
        from wildlift.rt.backends.cut3r import Cut3rBackend

        return Cut3rBackend(_need(cut3r_src, "--cut3r-src", name),
                            _need(checkpoint, "--checkpoint", name),
                            trust_checkpoint=trust_checkpoint)
    raise InputError(f"unknown reconstruction backend {name!r}")


def segmentation_backend(name: str, *, input_dir: Path | None = None, index: str = "frame",
                         models: Path | None = None, tile: int | None = None, seed: int = 0
                         ) -> SegmentationBackend:
    """The named segmentation backend, configured from CLI-style options."""
    if name == "precomputed":
        from wildlift.rt.backends.precomputed import PrecomputedSegmentation

        return PrecomputedSegmentation(_need(input_dir, "--input", name), index=index)
    if name == "synthetic":
        from wildlift.rt.backends.synthetic import SyntheticSegmentation

        return SyntheticSegmentation(_need(input_dir, "--input", name), seed=seed)
    if name == "grounded-sam2":
        from wildlift.rt.backends.grounded_sam2 import GroundedSam2Backend

        return GroundedSam2Backend(_need(models, "--models", name), tile=tile)
    raise InputError(f"unknown segmentation backend {name!r}")
