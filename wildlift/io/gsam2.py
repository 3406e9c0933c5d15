"""Grounded-SAM-2 demo results: one JSON file per frame.

Layout (``grounded_sam2_*_demo.py``): ``{"image_path", "annotations": [{"class_name",
"bbox" [x1, y1, x2, y2] pixels, "segmentation" {"size": [h, w], "counts": COCO RLE},
"score"}], "box_format": "xyxy", "img_width", "img_height"}``. ``score`` is SAM 2's
predicted IoU, written as a float or as a one-element list depending on the demo.
Files are named ``<image stem>_results.json``.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wildlift.errors import InputError, shown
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


def _finite(value: object, what: str, where: str) -> float:
    """``value`` as a finite float; bools, strings and NaN/inf (which Python's json reads
    from ``NaN``/``Infinity``/``1e999``) are refused."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{where}: {what} must be a number, got {shown(value)}")
    try:
        number = float(value)
    except OverflowError:  # an int past the float range
        raise InputError(f"{where}: {what} {shown(value)} is out of range") from None
    if not math.isfinite(number):
        raise InputError(f"{where}: {what} {shown(value)} is not a finite number")
    return number


def _dimension(document: dict, key: str, path: Path) -> int:
    """A non-negative whole ``img_width``/``img_height``; ``64.0`` counts as 64."""
    if key not in document:
        raise InputError(f"{path}: missing or malformed field: no {key!r}")
    number = _finite(document[key], key, str(path))
    if number < 0 or not number.is_integer():
        raise InputError(f"{path}: {key} {shown(document[key])} is not a whole number >= 0")
    return int(number)


def _field(mapping: dict, key: str, kind: type, where: str) -> object:
    if key not in mapping:
        raise InputError(f"{where}: missing or malformed field: no {key!r}")
    value = mapping[key]
    if not isinstance(value, kind):
        raise InputError(f"{where}: missing or malformed field: {key!r} is "
                         f"{type(value).__name__}, not {kind.__name__}")
    return value


def _score(value: object, where: str) -> float:
    if isinstance(value, list) and len(value) == 1:
        value = value[0]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{where}: score must be a number or a one-element list")
    return _finite(value, "score", where)


def _detection(item: object, where: str, height: int, width: int) -> Detection:
    if not isinstance(item, dict):
        raise InputError(f"{where}: missing or malformed field: not an object")
    segmentation = _field(item, "segmentation", dict, where)
    size = _field(segmentation, "size", list, where)
    if size != [height, width]:
        raise InputError(f"{where}: mask size {shown(size)} is not the image's "
                         f"[{height}, {width}]")
    if "counts" not in segmentation:
        raise InputError(f"{where}: missing or malformed field: no 'counts'")
    mask_rle = {"size": list(size), "counts": segmentation["counts"]}
    try:
        rle.area(mask_rle)  # validates the counts
    except InputError as error:
        raise InputError(f"{where}: {error}") from None
    bbox = _field(item, "bbox", list, where)
    if len(bbox) != 4:
        raise InputError(f"{where}: bbox has {len(bbox)} values, not 4 (x1, y1, x2, y2)")
    x1, y1, x2, y2 = (_finite(v, "bbox value", where) for v in bbox)
    class_name = _field(item, "class_name", str, where)
    if "score" not in item:
        raise InputError(f"{where}: missing or malformed field: no 'score'")
    return Detection(str(class_name), (x1, y1, x2, y2), mask_rle, _score(item["score"], where))


def read_results(path: Path) -> FrameResults:
    """Read one results file; anything malformed is an `InputError` naming the file (and
    the annotation), non-finite numbers included."""
    path = Path(path)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    # ValueError: JSON syntax, bad UTF-8, ints of over 4300 digits; RecursionError: arrays
    # or objects nested deeper than the interpreter's stack.
    except (OSError, ValueError, RecursionError) as error:
        reason = (error.strerror or error) if isinstance(error, OSError) else error
        raise InputError(f"{path}: not a readable Grounded-SAM-2 results file: "
                         f"{str(reason)[:200]}") from None
    if not isinstance(document, dict):
        raise InputError(f"{path}: not a Grounded-SAM-2 results file: the JSON is a "
                         f"{type(document).__name__}, not an object")
    width, height = _dimension(document, "img_width", path), _dimension(document, "img_height",
                                                                        path)
    # The masks are capped at rle.MAX_PIXELS, so an image past it could hold none.
    if width * height > rle.MAX_PIXELS:
        raise InputError(f"{path}: image size {width}x{height} is over the "
                         f"{rle.MAX_PIXELS}-pixel limit")
    box_format = document.get("box_format", "xyxy")
    if box_format != "xyxy":
        raise InputError(f"{path}: box_format {shown(box_format)} is not xyxy")
    annotations = _field(document, "annotations", list, str(path))
    detections = tuple(_detection(item, f"{path}: annotation {i}", height, width)
                       for i, item in enumerate(annotations))
    image_path = document.get("image_path", "")
    if not isinstance(image_path, str):
        raise InputError(f"{path}: image_path must be a string, got {shown(image_path)}")
    return FrameResults(image_path, width, height, detections)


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
