"""Grounded-SAM-2 demo results: one JSON file per frame.

Layout (``grounded_sam2_*_demo.py``): ``{"image_path", "annotations": [{"class_name",
"bbox" [x1, y1, x2, y2] pixels, "segmentation" {"size": [h, w], "counts": COCO RLE},
"score"}], "box_format": "xyxy", "img_width", "img_height"}``. ``score`` is SAM 2's
predicted IoU, written as a float or as a one-element list depending on the demo.
Files are named ``<image stem>_results.json``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wildlift.errors import InputError
from wildlift.io import rle

RESULTS_SUFFIX = "_results.json"


@dataclass(frozen=True)
class Detection:
    """One annotation: ``class_name``, ``bbox`` (x1, y1, x2, y2) pixels, ``rle`` (COCO,
    compressed counts), ``score`` in [0, 1]."""

    class_name: str
    bbox: tuple[float, float, float, float]
    rle: dict
    score: float

    def mask(self) -> np.ndarray:
        return rle.decode(self.rle)


@dataclass(frozen=True)
class FrameResults:
    image_path: str
    width: int
    height: int
    detections: tuple[Detection, ...]


def results_name(image_stem: str) -> str:
    return f"{image_stem}{RESULTS_SUFFIX}"


def write_results(path: Path, results: FrameResults) -> None:
    document = {
        "image_path": results.image_path,
        "annotations": [
            {"class_name": d.class_name, "bbox": [float(v) for v in d.bbox],
             "segmentation": {"size": list(d.rle["size"]), "counts": d.rle["counts"]},
             "score": float(d.score)}
            for d in results.detections
        ],
        "box_format": "xyxy",
        "img_width": results.width,
        "img_height": results.height,
    }
    Path(path).write_text(json.dumps(document, indent=4) + "\n", encoding="utf-8")


def _score(value: object, where: str) -> float:
    if isinstance(value, list) and len(value) == 1:
        value = value[0]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{where}: score must be a number or a one-element list")
    return float(value)


def read_results(path: Path) -> FrameResults:
    """Read one results file; anything malformed is an `InputError` naming the file."""
    path = Path(path)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(f"{path}: not a readable Grounded-SAM-2 results file: {error}") from None
    try:
        width, height = int(document["img_width"]), int(document["img_height"])
        if document.get("box_format", "xyxy") != "xyxy":
            raise InputError(f"{path}: box_format {document['box_format']!r} is not xyxy")
        detections = []
        for i, item in enumerate(document["annotations"]):
            where = f"{path}: annotation {i}"
            segmentation = item["segmentation"]
            mask_rle = {"size": list(segmentation["size"]), "counts": segmentation["counts"]}
            if mask_rle["size"] != [height, width]:
                raise InputError(f"{where}: mask size {mask_rle['size']} is not the image's "
                                 f"[{height}, {width}]")
            rle.area(mask_rle)  # validates the counts
            x1, y1, x2, y2 = (float(v) for v in item["bbox"])
            detections.append(Detection(str(item["class_name"]), (x1, y1, x2, y2), mask_rle,
                                        _score(item["score"], where)))
    except (KeyError, TypeError, ValueError) as error:
        raise InputError(f"{path}: missing or malformed field: {error}") from None
    return FrameResults(str(document.get("image_path", "")), width, height, tuple(detections))


def result_files(folder: Path) -> list[tuple[int, Path]]:
    """(frame number, path) of every results file in ``folder``, by frame number: the last
    run of digits in the image stem names the frame."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such Grounded-SAM-2 results folder")
    out = []
    for path in folder.glob(f"*{RESULTS_SUFFIX}"):
        digits = re.findall(r"\d+", path.name[: -len(RESULTS_SUFFIX)])
        if not digits:
            raise InputError(f"{path}: no frame number in the file name")
        out.append((int(digits[-1]), path))
    out.sort()
    return out
