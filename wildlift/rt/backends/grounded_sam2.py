"""Grounded SAM 2: Grounding DINO boxes from a text prompt, then SAM 2 masks in the boxes.

Both models run through Hugging Face transformers from local folders only
(``from_pretrained(path, local_files_only=True)``); ``models`` holds::

    models/
      grounding-dino/   config.json, weights, tokenizer and processor files
                        (a Grounding DINO or MM Grounding DINO checkpoint's folder)
      sam2/             config.json and weights of a transformers ``Sam2Model``

as ``save_pretrained`` writes them, e.g. ``IDEA-Research/grounding-dino-tiny`` and a
transformers SAM 2.1 checkpoint downloaded once elsewhere.

Per frame:

- Grounding DINO sees the prompt as ``"zebra. elephant."`` (lower case). A box is kept
  when its confidence (best token over the whole text) exceeds ``box_threshold``; its
  class is the prompt class whose tokens it matches best, and it is dropped unless that
  match exceeds ``text_threshold``.
- With ``tile``, Grounding DINO also runs on ``tile`` x ``tile`` windows overlapping by
  ``tile_overlap`` (small animals vanish at the detector's input size); the boxes of all
  windows and of the whole frame are merged by greedy NMS at IoU > 0.5, highest
  confidence first, whatever their class.
- SAM 2 takes the whole frame (resized to its square input, ImageNet-normalised: done
  here since transformers' ``Sam2ImageProcessor`` requires torchvision) and all boxes
  at once; each mask's logits are resized to the frame and thresholded at > 0. A box
  whose mask comes out empty is dropped.
- ``score`` is SAM 2's predicted IoU, as in Grounded-SAM-2's JSON results; the Grounding
  DINO confidence only selects and orders the boxes.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from wildlift.errors import BackendError, InputError
from wildlift.io import rle
from wildlift.io.gsam2 import Detection
from wildlift.rt.types import FrameDetections, VideoFrame

DINO_FOLDER, SAM2_FOLDER = "grounding-dino", "sam2"
DINO_TYPES = ("grounding-dino", "mm-grounding-dino")
NMS_IOU = 0.5
# SAM 2's training normalisation (ImageNet), as its image processor applies it.
SAM2_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
SAM2_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


class GroundedSam2Backend:
    """Text-prompted instance masks from the two model folders under ``models``."""

    name = "grounded-sam2"

    def __init__(self, models: Path, *, box_threshold: float = 0.25,
                 text_threshold: float = 0.25, tile: int | None = None,
                 tile_overlap: float = 0.2, device: str = "cpu") -> None:
        self.models = Path(models)
        self.box_threshold = float(box_threshold)
        self.text_threshold = float(text_threshold)
        self.tile = None if tile is None else int(tile)
        self.tile_overlap = float(tile_overlap)
        self.device = device
        if self.tile is not None and self.tile < 16:
            raise BackendError(f"tile must be at least 16 pixels, got {self.tile}")
        if not 0.0 <= self.tile_overlap < 1.0:
            raise BackendError(f"tile_overlap must be in [0, 1), got {self.tile_overlap}")
        if not self.models.is_dir():
            raise BackendError(f"{self.models}: no model folder there")
        _check_folder(self.models / DINO_FOLDER, DINO_TYPES)
        _check_folder(self.models / SAM2_FOLDER, ("sam2",))
        self._processor: Any = None
        self._dino: Any = None
        self._sam: Any = None

    def describe(self) -> dict[str, Any]:
        return {
            "backend": self.name, "models": str(self.models), "device": self.device,
            "box_threshold": self.box_threshold, "text_threshold": self.text_threshold,
            "tile": self.tile, "tile_overlap": self.tile_overlap, "nms_iou": NMS_IOU,
            "score": "SAM 2 predicted IoU (Grounding DINO confidence only selects boxes)",
        }

    def load(self) -> None:
        """Load both models (done by the first `segment`)."""
        if self._sam is not None:
            return
        transformers = _import_transformers()
        dino_path, sam_path = self.models / DINO_FOLDER, self.models / SAM2_FOLDER
        # Both DINO kinds share this processor; it picks its PIL backend without torchvision.
        self._processor = _load(transformers.GroundingDinoProcessor, dino_path,
                                "Grounding DINO processor")
        self._dino = _load(transformers.AutoModelForZeroShotObjectDetection, dino_path,
                           "Grounding DINO").to(self.device).eval()
        self._sam = _load(transformers.Sam2Model, sam_path, "SAM 2").to(self.device).eval()

    def segment(self, frames: Iterable[VideoFrame], prompt: Sequence[str]
                ) -> Iterator[FrameDetections]:
        classes = prompt_classes(prompt)
        self.load()
        for frame in frames:
            yield FrameDetections(frame.frame, self._segment(frame.rgb, classes))

    def _segment(self, rgb: np.ndarray, classes: list[str]) -> tuple[Detection, ...]:
        boxes, _, labels = self.detect(rgb, classes)
        if not len(boxes):
            return ()
        return tuple(
            Detection(classes[label], tuple(float(v) for v in box), rle.encode(mask),
                      float(np.clip(iou, 0.0, 1.0)))
            for box, label, (mask, iou) in zip(boxes, labels, self._masks(rgb, boxes),
                                               strict=True)
            if mask.any())

    def detect(self, rgb: np.ndarray, classes: list[str]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Boxes ``(N, 4)`` xyxy frame pixels, DINO confidences ``(N,)`` and class indices
        ``(N,)`` of one frame ``(H, W, 3)``, over the whole frame and any tiles, merged."""
        height, width = rgb.shape[:2]
        windows = [(0, 0, width, height)]
        if self.tile is not None:
            windows += [w for w in tile_windows(width, height, self.tile, self.tile_overlap)
                        if w != windows[0]]
        found = []
        for x0, y0, x1, y1 in windows:
            boxes, scores, labels = self.ground(rgb[y0:y1, x0:x1], classes)
            found.append((boxes + [x0, y0, x0, y0], scores, labels))
        boxes, scores, labels = (np.concatenate(parts) for parts in zip(*found, strict=True))
        keep = nms(boxes, scores, NMS_IOU)
        return boxes[keep], scores[keep], labels[keep]

    def ground(self, rgb: np.ndarray, classes: list[str]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Grounding DINO on one image ``(h, w, 3)``: boxes ``(N, 4)`` xyxy in its pixels
        (clipped to it), confidences ``(N,)``, class indices ``(N,)``."""
        import torch

        height, width = rgb.shape[:2]
        inputs = self._processor(images=np.ascontiguousarray(rgb), text=prompt_text(classes),
                                 return_tensors="pt").to(self.device)
        with torch.no_grad():
            outputs = self._dino(**inputs)
        result = self._processor.post_process_grounded_object_detection(
            outputs, inputs.input_ids, threshold=self.box_threshold,
            text_threshold=self.text_threshold, target_sizes=[(height, width)])[0]
        # Which prompt class each kept box matched: the post-processor keeps boxes in
        # query order by the same best-token confidence, so its picks line up with these.
        probs = torch.sigmoid(outputs.logits[0].float())  # (Q, T)
        kept = probs.max(dim=-1).values > self.box_threshold
        scores = result["scores"].float().cpu()
        if int(kept.sum()) != len(scores) or not torch.allclose(
                probs.max(dim=-1).values[kept].cpu(), scores):
            raise BackendError("Grounding DINO's post-processing kept boxes this backend "
                               "cannot match to their queries (transformers changed?)")
        spans = self._class_spans(inputs.input_ids[0].tolist(), classes)
        per_class = torch.stack([probs[kept][:, a:b].max(dim=-1).values for a, b in spans], -1)
        match, labels = per_class.max(dim=-1)
        boxes = result["boxes"].float().cpu().numpy().astype(np.float64).reshape(-1, 4)
        boxes = np.clip(boxes, 0.0, [width, height, width, height])
        ok = ((match.cpu().numpy() > self.text_threshold)
              & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1]))
        return boxes[ok], scores.numpy().astype(np.float64)[ok], labels.cpu().numpy()[ok]

    def _class_spans(self, input_ids: list[int], classes: list[str]) -> list[tuple[int, int]]:
        """Token index ranges [a, b) of each class in the tokenised prompt ("a. b.")."""
        dot = self._processor.tokenizer.convert_tokens_to_ids(".")
        ends = [i for i, token in enumerate(input_ids) if token == dot]
        starts = [1] + [end + 1 for end in ends[:-1]]  # the text follows [CLS]
        spans = list(zip(starts, ends, strict=True))
        if len(spans) != len(classes) or any(a >= b for a, b in spans):
            raise BackendError(f"the prompt {prompt_text(classes)!r} does not tokenise into one "
                               f"span per class (too long for the model's text length?)")
        return spans

    def _masks(self, rgb: np.ndarray, boxes: np.ndarray) -> Iterator[tuple[np.ndarray, float]]:
        """SAM 2's mask ``(H, W)`` bool at the frame's size and predicted IoU, box by box
        (upsampled one at a time: a hundred 4K masks at once would take gigabytes)."""
        import torch

        height, width = rgb.shape[:2]
        side_h, side_w = _sam_input_size(self._sam.config)
        image = cv2.resize(rgb, (side_w, side_h), interpolation=cv2.INTER_LINEAR)
        image = (image.astype(np.float32) / 255.0 - SAM2_MEAN) / SAM2_STD
        pixels = torch.from_numpy(image.transpose(2, 0, 1).copy())[None].to(self.device)
        scale = np.array([side_w / width, side_h / height] * 2)
        prompts = torch.from_numpy((boxes * scale).astype(np.float32))[None].to(self.device)
        with torch.no_grad():
            out = self._sam(pixel_values=pixels, input_boxes=prompts, multimask_output=False)
        ious = out.iou_scores[0, :, 0].float().cpu().numpy()
        for low_res, iou in zip(out.pred_masks[0].float(), ious, strict=True):  # (1, h, w)
            logits = torch.nn.functional.interpolate(low_res[None], (height, width),
                                                     mode="bilinear", align_corners=False)
            yield (logits[0, 0] > 0).cpu().numpy(), float(iou)


def prompt_classes(prompt: Sequence[str]) -> list[str]:
    """The prompt's class names, lower case and stripped, each once, in order."""
    if isinstance(prompt, str):
        prompt = [prompt]
    classes = list(dict.fromkeys(str(name).strip().lower() for name in prompt))
    if not classes or any(not name or "." in name for name in classes):
        raise InputError(f"the prompt needs class names without dots, got {list(prompt)!r}")
    return classes


def prompt_text(classes: Sequence[str]) -> str:
    """Grounding DINO's text form: ``"zebra. elephant."``."""
    return "".join(f"{name}. " for name in classes).strip()


def tile_windows(width: int, height: int, tile: int, overlap: float
                 ) -> list[tuple[int, int, int, int]]:
    """Windows ``(x0, y0, x1, y1)`` of at most ``tile`` pixels a side covering the frame,
    neighbours overlapping by at least ``overlap`` of a tile; the last row and column
    sit against the frame's far edges."""
    stride = max(1, int(tile * (1.0 - overlap)))

    def starts(length: int) -> list[int]:
        if length <= tile:
            return [0]
        return sorted(set(range(0, length - tile, stride)) | {length - tile})

    return [(x, y, min(x + tile, width), min(y + tile, height))
            for y in starts(height) for x in starts(width)]


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float) -> np.ndarray:
    """Indices of the boxes ``(N, 4)`` xyxy that greedy non-maximum suppression keeps,
    best score first: each removes the later ones overlapping it by IoU > ``iou``."""
    order = np.argsort(-scores, kind="stable")
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    keep = []
    while order.size:
        best, rest = order[0], order[1:]
        keep.append(best)
        lo = np.maximum(boxes[best, :2], boxes[rest, :2])
        hi = np.minimum(boxes[best, 2:], boxes[rest, 2:])
        inter = np.prod(np.clip(hi - lo, 0.0, None), axis=1)
        order = rest[inter <= iou * (area[best] + area[rest] - inter)]
    return np.array(keep, dtype=np.int64)


def _sam_input_size(config: Any) -> tuple[int, int]:
    size = config.vision_config.backbone_config.image_size
    return (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))


def _check_folder(folder: Path, model_types: tuple[str, ...]) -> None:
    """A readable Hugging Face model folder of one of ``model_types``."""
    if not folder.is_dir():
        raise BackendError(f"{folder.parent}: no {folder.name}/ inside (grounded-sam2 needs "
                           f"{DINO_FOLDER}/ and {SAM2_FOLDER}/ model folders)")
    config = folder / "config.json"
    try:
        model_type = json.loads(config.read_text(encoding="utf-8")).get("model_type")
    except (OSError, ValueError, AttributeError) as error:
        raise BackendError(f"{config}: not a readable Hugging Face config: {error}") from None
    if model_type not in model_types:
        raise BackendError(f"{folder}: holds a {model_type!r} model, expected "
                           f"{' or '.join(map(repr, model_types))}")


def _load(cls: Any, folder: Path, what: str) -> Any:
    try:
        return cls.from_pretrained(str(folder), local_files_only=True)
    except Exception as error:  # OSError, ValueError, ...: any failure is one message
        raise BackendError(f"{folder}: cannot load {what}: {error}") from None


def _import_transformers() -> Any:
    try:
        import torch  # noqa: F401
        import transformers
    except ImportError as error:
        raise BackendError(f"the grounded-sam2 backend needs {error.name}: pip install "
                           f"torch==2.13.0 'wildlift[models]'") from None
    return transformers
