"""The CUT3R backend end to end, against a fake CUT3R checkout written by the tests.

CUT3R's code may not be copied here (CC BY-NC-SA), so ``fake_checkout`` writes a tiny
``src/dust3r`` + ``src/croco`` with the surface the backend touches: ``dust3r.model``'s
``ARCroco3DStereo`` / ``ARCroco3DStereoConfig``, the per-view ``_forward_encoder`` /
``_forward_decoder_step`` state update, the output keys and shapes, the croco path hook,
and croco's pure-torch ``RoPE2D``, which fails on the pose token's position -1 as the
real one does. The fake model returns a known tilted plane seen through a known focal
length, a pose that advances with each state update, and a confidence read off the
input image, so every output is checkable.
"""

from __future__ import annotations

import argparse
import math
import sys
import types
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from support.reliability import record  # noqa: E402

from wildlift.errors import BackendError  # noqa: E402
from wildlift.geometry import is_rotation  # noqa: E402
from wildlift.io.cut3r import Cut3rLayout  # noqa: E402
from wildlift.rt.backends.cut3r import (  # noqa: E402
    CUT3R_512_DPT,
    Cut3rBackend,
    estimate_focal,
    patch_rope,
    rope2d,
)
from wildlift.rt.types import VideoFrame  # noqa: E402

FOCAL = 40.0
STEP_SHIFT = 0.5  # metres along x per state update
STEP_TURN = 0.1  # radians about y per state update

PATH_TO_CROCO = '''
import os, sys
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "croco"))
'''

POS_EMBED = '''
import torch


class RoPE2D(torch.nn.Module):
    def __init__(self, freq=100.0, F0=1.0):
        super().__init__()
        self.base, self.F0 = freq, F0

    def forward(self, tokens, positions):
        if (positions < 0).any():  # the real fallback's table lookup fails the same way
            raise IndexError("index out of range in self")
        return tokens
'''

MODEL_TEMPLATE = '''
import math
import torch
import dust3r.utils.path_to_croco  # noqa: F401
from models.pos_embed import RoPE2D

FOCAL, STEP_SHIFT, STEP_TURN = {focal}, {shift}, {turn}


class ARCroco3DStereoConfig:
    def __init__(self, **kwargs):
        self.kwargs = kwargs


class ARCroco3DStereo(torch.nn.Module):
    def __init__(self, config):
        super().__init__()
        self.config = config
        self.rope = RoPE2D(freq=100.0)
        self.proj = torch.nn.Linear(3, 8)
        self.pose_token = torch.nn.Parameter(torch.zeros(1, 1, 8))
        self.encoder_calls = 0
        self.decoder_indices = []

    def _forward_encoder(self, views):
        self.encoder_calls += 1
        feats, poss, shapes = [], [], []
        for view in views:
            b, _, h, w = view["img"].shape
            feats.append(self.proj(view["img"].flatten(2).transpose(1, 2)))
            grid = torch.stack(torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij"))
            poss.append(grid.reshape(2, -1).T[None].expand(b, -1, -1))
            shapes.append(view["true_shape"])
        state = torch.zeros(b, 4, 8)
        mem = torch.zeros(b, 4, 16)
        return (feats, poss, shapes), (state.clone(), mem.clone(), state, torch.zeros(b, 4, 2), mem)

    def _forward_decoder_step(self, views, i, feat_i, pos_i, shape_i, init_state_feat,
                              init_mem, state_feat, state_pos, mem):
        view = views[i]
        self.decoder_indices.append(i)
        b = feat_i.shape[0]
        token = self.pose_token.expand(b, -1, -1) if i == 0 else feat_i.mean(1, keepdim=True)
        tokens = torch.cat([token, feat_i], 1)[:, None]
        self.rope(tokens, torch.cat([-torch.ones(b, 1, 2, dtype=pos_i.dtype), pos_i], 1))
        step = float(state_feat[0, 0, 0])
        h, w = (int(s) for s in shape_i[0])
        v, u = torch.meshgrid(torch.arange(h).float(), torch.arange(w).float(), indexing="ij")
        z = 2.0 + 0.01 * v
        pts = torch.stack([(u - w // 2) * z / FOCAL, (v - h // 2) * z / FOCAL, z], -1)[None]
        conf = 1.0 + (view["img"][0].mean(0) + 1.0) / 2.0
        half = STEP_TURN * step / 2
        # a quaternion of norm 2: the backend must normalise
        quat = [2 * math.cos(half), 0.0, 2 * math.sin(half), 0.0]
        pose = torch.tensor([[STEP_SHIFT * step, 0.0, 0.0, *quat]])
        res = {{"pts3d_in_self_view": pts, "conf_self": conf[None], "pts3d_in_other_view": pts,
               "conf": conf[None], "camera_pose": pose}}
        return res, (state_feat + 1.0, mem)
'''


def model_source(focal: float = FOCAL) -> str:
    return MODEL_TEMPLATE.format(focal=focal, shift=STEP_SHIFT, turn=STEP_TURN)


def fake_checkout(root: Path, model: str | None = None) -> Path:
    files = {
        "src/dust3r/__init__.py": "",
        "src/dust3r/utils/__init__.py": "",
        "src/dust3r/utils/path_to_croco.py": PATH_TO_CROCO,
        "src/dust3r/model.py": model_source() if model is None else model,
        "src/croco/models/pos_embed.py": POS_EMBED,  # croco's models/ has no __init__
    }
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    return root


def fake_state_dict() -> dict:
    gen = torch.Generator().manual_seed(0)
    return {"proj.weight": torch.randn(8, 3, generator=gen), "proj.bias": torch.zeros(8),
            "pose_token": torch.zeros(1, 1, 8)}


@pytest.fixture(autouse=True)
def isolated_imports():
    """Loading a checkout adds to sys.path and sys.modules; later tests should not see it."""
    path = list(sys.path)
    yield
    sys.path[:] = path
    for name in [n for n in sys.modules if n.split(".")[0] in ("dust3r", "models")]:
        del sys.modules[name]


@pytest.fixture
def checkout(tmp_path) -> Path:
    return fake_checkout(tmp_path / "CUT3R")


@pytest.fixture
def checkpoint(tmp_path) -> Path:
    """Shaped like the release: the weights under "model" beside a pickled config."""
    path = tmp_path / "weights" / "cut3r_512_dpt_4_64.pth"
    path.parent.mkdir()
    args = argparse.Namespace(model="ARCroco3DStereo(ARCroco3DStereoConfig(...))")
    torch.save({"model": fake_state_dict(), "args": args, "epoch": 3}, path)
    return path


def frames(n: int = 3, width: int = 80, height: int = 60) -> list[VideoFrame]:
    rng = np.random.default_rng(1)
    return [VideoFrame(i, 10 * i, i / 10, rng.integers(0, 256, (height, width, 3), np.uint8))
            for i in range(n)]


def rotation_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_reconstructs_each_frame_at_model_resolution(checkout, checkpoint):
    backend = Cut3rBackend(checkout, checkpoint, size=64)
    video = frames()
    out = list(backend.reconstruct(video))
    layout = Cut3rLayout.for_frame(80, 60, 64)
    width, height = layout.model
    assert (width, height) == (64, 48)
    assert [r.frame for r in out] == [0, 1, 2]
    v, u = np.mgrid[0:height, 0:width].astype(float)
    for k, (rec, frame) in enumerate(zip(out, video, strict=True)):
        assert rec.layout == layout
        assert rec.depth.shape == rec.conf.shape == (height, width)
        np.testing.assert_allclose(rec.depth, 2.0 + 0.01 * v, rtol=1e-6)
        # conf is the fake's reading of the input: checks resize, crop and [-1, 1] scaling
        expected_conf = 1.0 + layout.to_model_image(frame.rgb).mean(-1) / 255.0
        np.testing.assert_allclose(rec.conf, expected_conf, atol=1e-5)
        assert rec.cam2world.shape == (4, 4)
        np.testing.assert_array_equal(rec.cam2world[3], [0, 0, 0, 1])
        assert is_rotation(rec.cam2world[:3, :3])
        np.testing.assert_allclose(rec.cam2world[:3, :3], rotation_y(STEP_TURN * k), atol=1e-6)
        np.testing.assert_allclose(rec.cam2world[:3, 3], [STEP_SHIFT * k, 0, 0], atol=1e-6)
        assert (rec.K[0, 2], rec.K[1, 2]) == (width // 2, height // 2)
        np.testing.assert_allclose([rec.K[0, 0], rec.K[1, 1]], FOCAL, rtol=1e-5)
        # unprojecting with K and the pose gives back the points the fake drew
        z = 2.0 + 0.01 * v
        drawn = np.stack([(u - width // 2) * z / FOCAL, (v - height // 2) * z / FOCAL, z], -1)
        in_camera = (rec.points_world() - rec.cam2world[:3, 3]) @ rec.cam2world[:3, :3]
        np.testing.assert_allclose(in_camera, drawn, atol=1e-5)
    model = backend._model
    assert model.encoder_calls == 3  # one view per call: memory does not grow with length
    assert model.decoder_indices == [0, 1, 1]  # pose token on the first view only
    assert model.config.kwargs == CUT3R_512_DPT
    assert backend.describe()["rope"].startswith("torch")


def test_streams_one_frame_at_a_time(checkout, checkpoint):
    backend = Cut3rBackend(checkout, checkpoint, size=64)
    taken = []

    def source():
        for frame in frames(3):
            taken.append(frame.frame)
            yield frame

    stream = backend.reconstruct(source())
    first = next(stream)
    assert first.frame == 0 and taken == [0] and backend._model.encoder_calls == 1
    assert [r.frame for r in stream] == [1, 2]


def test_each_call_starts_a_fresh_sequence(checkout, checkpoint):
    backend = Cut3rBackend(checkout, checkpoint, size=64)
    list(backend.reconstruct(frames(2)))
    again = list(backend.reconstruct(frames(2)))
    np.testing.assert_allclose(again[0].cam2world, np.eye(4), atol=1e-12)


def test_portrait_frames_and_safetensors(checkout, tmp_path):
    from safetensors.torch import save_file

    path = tmp_path / "cut3r.safetensors"
    save_file(fake_state_dict(), path)
    rec = next(Cut3rBackend(checkout, path, size=64).reconstruct(frames(1, 45, 90)))
    assert rec.layout.model == (32, 64) and rec.depth.shape == (64, 32)
    assert (rec.K[0, 2], rec.K[1, 2]) == (16, 32)


def test_checkpoint_may_sit_outside_the_checkout(checkout, checkpoint):
    assert not checkpoint.is_relative_to(checkout)
    assert next(Cut3rBackend(checkout, checkpoint, size=64).reconstruct(frames(1))).frame == 0


@pytest.mark.parametrize("case", ["no checkout", "no dust3r", "no checkpoint", "size 224"])
def test_bad_paths_and_settings(tmp_path, checkout, checkpoint, case):
    args = {
        "no checkout": (tmp_path / "nowhere", checkpoint, 512),
        "no dust3r": (tmp_path / "weights", checkpoint, 512),
        "no checkpoint": (checkout, tmp_path / "missing.pth", 512),
        "size 224": (checkout, checkpoint, 224),
    }[case]
    with pytest.raises(BackendError):
        Cut3rBackend(args[0], args[1], size=args[2])


def test_unreadable_checkpoint(checkout, tmp_path):
    path = tmp_path / "broken.pth"
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(BackendError, match="unreadable"):
        list(Cut3rBackend(checkout, path, size=64).reconstruct(frames(1)))


def test_missing_weights_are_refused(checkout, tmp_path):
    state = fake_state_dict()
    del state["pose_token"]
    path = tmp_path / "partial.pth"
    torch.save({"model": state}, path)
    with pytest.raises(BackendError, match="1 weights missing .first pose_token"):
        list(Cut3rBackend(checkout, path, size=64).reconstruct(frames(1)))


def test_missing_dependency_is_named(tmp_path, checkpoint):
    broken = fake_checkout(tmp_path / "broken", "import cut3r_dependency_not_installed\n")
    with pytest.raises(BackendError, match="'cut3r_dependency_not_installed'"):
        list(Cut3rBackend(broken, checkpoint, size=64).reconstruct(frames(1)))


def test_incomplete_checkout(tmp_path, checkpoint):
    root = fake_checkout(tmp_path / "nocroco")
    (root / "src/croco/models/pos_embed.py").unlink()
    with pytest.raises(BackendError, match="incomplete"):
        list(Cut3rBackend(root, checkpoint, size=64).reconstruct(frames(1)))


def test_two_checkouts_in_one_process(tmp_path, checkpoint):
    first = fake_checkout(tmp_path / "first")
    second = fake_checkout(tmp_path / "second", model_source(focal=80.0))
    for root, focal in ((first, FOCAL), (second, 80.0), (first, FOCAL)):
        rec = next(Cut3rBackend(root, checkpoint, size=64).reconstruct(frames(1)))
        assert rec.K[0, 0] == pytest.approx(focal)


def reference_rope(tokens: np.ndarray, positions: np.ndarray, base: float = 100.0) -> np.ndarray:
    """Each (channel j, channel j + d/2) pair of each half as a complex number, turned by
    position * base ** (-j / (d/2)): y turns the first half, x the second."""
    half = tokens.shape[-1] // 2
    quarter = half // 2
    theta = base ** (-np.arange(quarter) / quarter)
    out = np.empty_like(tokens)
    for axis in (0, 1):
        block = tokens[..., axis * half:(axis + 1) * half]
        turned = (block[..., :quarter] + 1j * block[..., quarter:]) * np.exp(
            1j * positions[:, None, :, axis, None] * theta)
        out[..., axis * half:axis * half + quarter] = turned.real
        out[..., axis * half + quarter:(axis + 1) * half] = turned.imag
    return out


@pytest.mark.parametrize("low, high", [(0, 40), (-40, 0), (-5, 5)])
def test_rope_matches_the_rotation_formula(low, high):
    rng = np.random.default_rng(2)
    tokens = rng.normal(size=(2, 3, 7, 16))
    positions = rng.integers(low, high + 1, size=(2, 7, 2))
    positions[0, 0] = -1  # the pose token
    got = rope2d(torch.from_numpy(tokens), torch.from_numpy(positions))
    np.testing.assert_allclose(got.numpy(), reference_rope(tokens, positions), atol=1e-5)


def test_rope_keeps_dtype_and_norms():
    tokens = torch.randn(1, 2, 5, 32, dtype=torch.float32)
    positions = torch.tensor([[[-1, -1], [0, 0], [0, 3], [7, 2], [12, 30]]])
    got = rope2d(tokens, positions)
    assert got.dtype == torch.float32 and got.shape == tokens.shape
    torch.testing.assert_close(got.norm(dim=-1), tokens.norm(dim=-1))
    torch.testing.assert_close(got[:, :, 1], tokens[:, :, 1])  # position 0 is the identity


def test_patch_rope_leaves_curope_alone():
    class CudaRope:
        def forward(self, tokens, positions):
            return tokens

    CudaRope.__module__ = "models.curope.curope2d"
    forward = CudaRope.forward
    pos_embed = types.ModuleType("models.pos_embed")
    pos_embed.RoPE2D = CudaRope
    assert patch_rope(pos_embed) == "curope"
    assert CudaRope.forward is forward


def test_focal_fit_shrugs_off_outliers():
    v, u = np.mgrid[0:48, 0:64].astype(float)
    z = 3.0 + 0.02 * u
    pts = np.stack([(u - 32) * z / 55.0, (v - 24) * z / 55.0, z], -1)
    rng = np.random.default_rng(3)
    bad = rng.random(z.shape) < 0.05
    pts[bad] *= rng.uniform(0.2, 3.0, size=(bad.sum(), 3))
    pts[0, 0] = [np.nan, 0.0, 1.0]
    pts[0, 1] = [1.0, 1.0, -2.0]  # behind the camera
    assert estimate_focal(pts, (32, 24)) == pytest.approx(55.0, rel=1e-3)
    assert math.isnan(estimate_focal(np.full((4, 4, 3), -1.0), (2, 2)))


def test_a_checkpoint_that_pickles_code_is_refused_unless_trusted(checkout, tmp_path):
    import fractions

    path = tmp_path / "odd.pth"
    # any class beyond tensors and plain containers could run code when unpickled
    torch.save({"model": fake_state_dict(), "args": fractions.Fraction(1, 3)}, path)
    with pytest.raises(BackendError, match="--trust-checkpoint"):
        Cut3rBackend(checkout, path, size=64)._state_dict(torch)
    state = Cut3rBackend(checkout, path, size=64, trust_checkpoint=True)._state_dict(torch)
    assert set(state) == set(fake_state_dict())
    record("security", "a checkpoint that pickles more than weights", refused=True,
           loads_with="--trust-checkpoint")
