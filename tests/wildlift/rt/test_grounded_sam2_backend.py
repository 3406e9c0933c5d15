"""The Grounded SAM 2 backend on tiny random-weight models built offline.

The models are real transformers Grounding DINO and SAM 2 at toy sizes (configs in
docs/architecture.md §8.1), with a BERT tokenizer over a vocabulary of the prompt words, saved
once per session the way a downloaded model folder looks. With thresholds at 0 the random
weights still produce boxes, so every code path runs; what the masks show means nothing.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

from wildlift.errors import BackendError, InputError  # noqa: E402
from wildlift.io import rle  # noqa: E402
from wildlift.rt.backends.grounded_sam2 import (  # noqa: E402
    GroundedSam2Backend,
    nms,
    prompt_classes,
    prompt_text,
    tile_windows,
)
from wildlift.rt.types import FrameDetections, VideoFrame  # noqa: E402

WIDTH, HEIGHT = 96, 64
PROMPT = ["Zebra", "elephant"]
VOCAB = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "zebra", "elephant", "giraffe"]


def build_models(root: Path) -> Path:
    torch.manual_seed(0)
    tokenizer = transformers.BertTokenizer(vocab={w: i for i, w in enumerate(VOCAB)},
                                           do_lower_case=True)
    dino = transformers.GroundingDinoForObjectDetection(transformers.GroundingDinoConfig(
        backbone_config=transformers.SwinConfig(
            embed_dim=16, depths=[1, 1, 1, 1], num_heads=[1, 1, 2, 2], window_size=7,
            out_indices=[2, 3, 4]),
        text_config=transformers.BertConfig(
            vocab_size=len(VOCAB), hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
            intermediate_size=64),
        d_model=32, encoder_layers=1, decoder_layers=2, encoder_ffn_dim=64, decoder_ffn_dim=64,
        encoder_attention_heads=2, decoder_attention_heads=2, num_queries=20, max_text_len=32,
        num_feature_levels=4))
    # A small input size keeps CPU time down; the deepest of four levels needs >= 128 px.
    image_processor = transformers.GroundingDinoImageProcessorPil(
        size={"shortest_edge": 128, "longest_edge": 256})
    processor = transformers.GroundingDinoProcessor(image_processor=image_processor,
                                                    tokenizer=tokenizer)
    dino.save_pretrained(root / "grounding-dino")
    processor.save_pretrained(root / "grounding-dino")
    hiera = transformers.Sam2HieraDetConfig(
        hidden_size=16, blocks_per_stage=[1, 1, 2, 1], embed_dim_per_stage=[16, 32, 64, 128],
        num_attention_heads_per_stage=[1, 1, 2, 2], window_size_per_stage=[8, 4, 4, 2],
        global_attention_blocks=[3], window_positional_embedding_background_size=[4, 4],
        image_size=[256, 256])
    sam = transformers.Sam2Model(transformers.Sam2Config(
        vision_config=transformers.Sam2VisionConfig(
            backbone_config=hiera, backbone_channel_list=[128, 64, 32, 16],
            backbone_feature_sizes=[[64, 64], [32, 32], [16, 16]], fpn_hidden_size=32),
        prompt_encoder_config=transformers.Sam2PromptEncoderConfig(hidden_size=32,
                                                                   image_size=256),
        mask_decoder_config=transformers.Sam2MaskDecoderConfig(hidden_size=32)))
    sam.save_pretrained(root / "sam2")
    return root


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One intra-op thread: these toy models are all overhead, and CI runs two workers on
    few cores, where torch's thread pool spends 20x the time waiting on itself."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def models(tmp_path_factory) -> Path:
    return build_models(tmp_path_factory.mktemp("gsam2") / "models")


@pytest.fixture(scope="session")
def backend(models) -> GroundedSam2Backend:
    b = GroundedSam2Backend(models, box_threshold=0.0, text_threshold=0.0)
    b.load()
    return b


def sharing(loaded: GroundedSam2Backend, other: GroundedSam2Backend) -> GroundedSam2Backend:
    """``other`` with ``loaded``'s models, spared a second load."""
    other._processor, other._dino, other._sam = loaded._processor, loaded._dino, loaded._sam
    return other


def frames(n: int = 2) -> list[VideoFrame]:
    rng = np.random.default_rng(4)
    return [VideoFrame(i, 5 * i, i / 5, rng.integers(0, 256, (HEIGHT, WIDTH, 3), np.uint8))
            for i in range(n)]


def check_detections(out: list[FrameDetections], frame_numbers: list[int]) -> None:
    assert [f.frame for f in out] == frame_numbers
    assert sum(len(f.detections) for f in out) > 0
    for f in out:
        for d in f.detections:
            assert d.class_name in ("zebra", "elephant")
            assert d.rle["size"] == [HEIGHT, WIDTH]
            mask = d.mask()
            assert mask.shape == (HEIGHT, WIDTH) and mask.any()
            x1, y1, x2, y2 = d.bbox
            assert 0 <= x1 < x2 <= WIDTH and 0 <= y1 < y2 <= HEIGHT
            assert 0.0 <= d.score <= 1.0


def test_segments_each_frame(backend):
    out = list(backend.segment(frames(), PROMPT))
    check_detections(out, [0, 1])


class SpySam:
    """Records each call of the SAM 2 model it stands for."""

    def __init__(self, model):
        self.model, self.config, self.calls = model, model.config, []

    def __call__(self, **inputs):
        out = self.model(**inputs)
        self.calls.append((inputs, out))
        return out


def test_masks_are_sam2_logits_upsampled_and_thresholded(backend, monkeypatch):
    rgb = frames(1)[0].rgb
    boxes, _, _ = backend.detect(rgb, ["zebra", "elephant"])
    spy = SpySam(backend._sam)
    monkeypatch.setattr(backend, "_sam", spy)
    detections = backend._segment(rgb, ["zebra", "elephant"])
    [(inputs, out)] = spy.calls  # one SAM 2 call per frame, all boxes at once
    assert inputs["pixel_values"].shape == (1, 3, 256, 256)
    np.testing.assert_allclose(inputs["input_boxes"][0].numpy(),
                               boxes * ([256 / WIDTH, 256 / HEIGHT] * 2), rtol=1e-6)
    logits = torch.nn.functional.interpolate(out.pred_masks[0], (HEIGHT, WIDTH),
                                             mode="bilinear", align_corners=False)[:, 0]
    masks = (logits > 0).numpy()
    ious = out.iou_scores[0, :, 0].numpy()
    assert [d.rle for d in detections] == [rle.encode(m) for m in masks if m.any()]
    assert [d.score for d in detections] == pytest.approx(
        [float(i) for i, m in zip(ious, masks, strict=True) if m.any()])


def test_thresholds_filter_boxes(models, backend):
    rgb = frames(1)[0].rgb
    _, scores, _ = backend.detect(rgb, ["zebra", "elephant"])
    cut = float(np.median(scores))
    strict = sharing(backend, GroundedSam2Backend(models, box_threshold=cut, text_threshold=0.0))
    _, kept, _ = strict.detect(rgb, ["zebra", "elephant"])
    assert 0 < len(kept) < len(scores) and (kept > cut).all()
    strict.text_threshold = 1.0  # no class token can beat it
    assert len(strict.detect(rgb, ["zebra", "elephant"])[0]) == 0


def test_tiling_maps_tile_boxes_to_the_frame(models, backend):
    tiled = sharing(backend, GroundedSam2Backend(models, box_threshold=0.0, text_threshold=0.0,
                                                 tile=48, tile_overlap=0.25))
    rgb = frames(1)[0].rgb
    classes = ["zebra", "elephant"]
    windows = [(0, 0, WIDTH, HEIGHT)] + tile_windows(WIDTH, HEIGHT, 48, 0.25)
    boxes, scores, _ = tiled.detect(rgb, classes)
    parts = [backend.ground(rgb[y0:y1, x0:x1], classes) for x0, y0, x1, y1 in windows]
    # Every merged box is some window's box moved by the window's origin...
    union = np.concatenate([b + [w[0], w[1], w[0], w[1]] for b, w in
                            zip((p[0] for p in parts), windows, strict=True)])
    union_scores = np.concatenate([p[1] for p in parts])
    assert len(boxes) > 0 and (boxes[:, 2] <= WIDTH).all() and (boxes[:, 3] <= HEIGHT).all()
    for box, score in zip(boxes, scores, strict=True):
        assert np.isclose(union, box).all(axis=1).any()
        assert np.isclose(union_scores, score).any()
    assert len(boxes) == len(nms(union, union_scores, 0.5))
    # ...and some come from tiles away from the frame's origin.
    assert any(not np.isclose(parts[0][0], box).all(axis=1).any() for box in boxes)
    out = list(tiled.segment(frames(), PROMPT))
    check_detections(out, [0, 1])


def test_tile_windows_cover_the_frame():
    windows = tile_windows(100, 70, 40, 0.2)
    covered = np.zeros((70, 100), bool)
    for x0, y0, x1, y1 in windows:
        assert x1 - x0 <= 40 and y1 - y0 <= 40
        covered[y0:y1, x0:x1] = True
    assert covered.all()
    xs = sorted({w[0] for w in windows})
    assert xs == [0, 32, 60] and sorted({w[1] for w in windows}) == [0, 30]
    assert tile_windows(30, 20, 40, 0.2) == [(0, 0, 30, 20)]


def test_nms_keeps_the_best_of_each_overlap():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30], [0, 0, 10, 4.0]])
    scores = np.array([0.6, 0.9, 0.5, 0.7])
    # box 1 beats box 0 (IoU 0.82); box 3 overlaps box 1 by IoU 0.36 and stays
    assert nms(boxes, scores, 0.5).tolist() == [1, 3, 2]
    assert nms(np.zeros((0, 4)), np.zeros(0), 0.5).tolist() == []


def test_prompt_forms():
    assert prompt_classes(["Zebra ", "elephant", "zebra"]) == ["zebra", "elephant"]
    assert prompt_text(["zebra", "elephant"]) == "zebra. elephant."
    for bad in ([], [""], ["zebra. elephant"]):
        with pytest.raises(InputError):
            prompt_classes(bad)


def test_bad_prompt_fails_before_loading(models):
    with pytest.raises(InputError):
        list(GroundedSam2Backend(models).segment(frames(1), []))


@pytest.mark.parametrize("case", ["no models", "no dino", "no sam2", "no config", "swapped",
                                  "no weights", "bad tile"])
def test_bad_model_folders(models, tmp_path, case):
    root = tmp_path / "models"
    shutil.copytree(models, root)
    if case == "no models":
        root = tmp_path / "nowhere"
    elif case == "no dino":
        shutil.rmtree(root / "grounding-dino")
    elif case == "no sam2":
        shutil.rmtree(root / "sam2")
    elif case == "no config":
        (root / "sam2" / "config.json").unlink()
    elif case == "swapped":
        config = json.loads((root / "sam2" / "config.json").read_text())
        (root / "grounding-dino" / "config.json").write_text(json.dumps(config))
    elif case == "no weights":
        (root / "sam2" / "model.safetensors").unlink()
        with pytest.raises(BackendError, match="cannot load SAM 2"):
            GroundedSam2Backend(root).load()
        return
    with pytest.raises(BackendError):
        GroundedSam2Backend(root, tile=8 if case == "bad tile" else None)
