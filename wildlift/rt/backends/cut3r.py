"""CUT3R in-process, from the user's own checkout and checkpoint.

CUT3R is not on PyPI and its licence (CC BY-NC-SA 4.0) rules out shipping any of its
code, so nothing of it lives here: ``<cut3r_src>/src`` goes on ``sys.path`` when the model
is loaded and ``dust3r.model`` is imported from there. The checkpoint may sit anywhere.

- Settings: the released ``cut3r_512_dpt_4_64.pth`` ones, built explicitly
  (`CUT3R_512_DPT`) rather than by evaluating the string the checkpoint carries; a
  checkpoint that leaves any of the model's weights unset is refused.
- Checkpoint: ``.pth`` is read with ``weights_only=True`` first; the released file pickles
  its hydra config, which needs a full unpickle (so load only files you trust).
  ``.safetensors`` (the state dict alone) needs no unpickling at all.
- Pre-processing: CUT3R's ``load_images`` for sizes other than 224 (long side to
  ``size``, centre crop to multiples of 16, values in [-1, 1]), via `Cut3rLayout`.
- Inference: one view at a time through the model's per-view state update
  (``_forward_encoder`` then ``_forward_decoder_step``), so memory stays flat however long
  the video; each `reconstruct` call starts a fresh state.
- Output per frame: depth = z of ``pts3d_in_self_view``, conf = ``conf_self``, cam2world
  from ``camera_pose`` (translation, then quaternion wxyz), and K = [[f, 0, W//2],
  [0, f, H//2], [0, 0, 1]] with f fitted to the self-view points (`estimate_focal`).
- Without the ``curope`` CUDA extension, CUT3R's pure-torch RoPE fails on the pose
  token's position -1; `rope2d` replaces its ``forward`` at load time.
"""

from __future__ import annotations

import argparse
import importlib
import pickle
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from wildlift.errors import BackendError
from wildlift.geometry import quat_to_matrix
from wildlift.io.cut3r import Cut3rLayout
from wildlift.rt.types import Reconstruction, VideoFrame

if TYPE_CHECKING:
    import torch

INF = float("inf")
CUT3R_512_DPT: dict[str, Any] = {
    "freeze": "encoder", "state_size": 768, "state_pe": "2d", "pos_embed": "RoPE100",
    "rgb_head": True, "pose_head": True, "img_size": (512, 512), "head_type": "dpt",
    "output_mode": "pts3d+pose", "depth_mode": ("exp", -INF, INF), "conf_mode": ("exp", 1, INF),
    "pose_mode": ("exp", -INF, INF), "enc_embed_dim": 1024, "enc_depth": 24,
    "enc_num_heads": 16, "dec_embed_dim": 768, "dec_depth": 12, "dec_num_heads": 12,
    # CUT3R's own loader swaps these in for inference on any aspect ratio.
    "patch_embed_cls": "PatchEmbedDust3R", "landscape_only": False,
}
"""``ARCroco3DStereoConfig`` keywords of ``cut3r_512_dpt_4_64.pth`` (its
``config/dpt_512_vary_4_64.yaml``, with the loader's inference overrides)."""

# Top-level modules a CUT3R checkout provides (croco's package is called ``models``).
_CUT3R_MODULES = ("dust3r", "models")
_loaded_roots: set[Path] = set()


class Cut3rBackend:
    """Reconstruction by CUT3R, loaded from ``cut3r_src`` (a checkout) and ``checkpoint``."""

    name = "cut3r"

    def __init__(self, cut3r_src: Path, checkpoint: Path, *, device: str = "cpu",
                 size: int = 512, trust_checkpoint: bool = False) -> None:
        self.cut3r_src = Path(cut3r_src)
        # A pickle may run code when loaded: only tensors and plain containers (and the
        # release's argparse config) load, unless the user vouches for the file.
        self.trust_checkpoint = trust_checkpoint
        self.checkpoint = Path(checkpoint)
        self.device = device
        self.size = int(size)
        if not self.cut3r_src.is_dir():
            raise BackendError(f"{self.cut3r_src}: no CUT3R checkout there")
        if not (self.cut3r_src / "src" / "dust3r").is_dir():
            raise BackendError(f"{self.cut3r_src}: not a CUT3R checkout (no src/dust3r inside)")
        if not self.checkpoint.is_file():
            raise BackendError(f"{self.checkpoint}: no CUT3R checkpoint there")
        if self.size == 224 or self.size < 16 or self.size % 16:
            # 224 is the linear model's square crop, which Cut3rLayout does not describe.
            raise BackendError(f"CUT3R size must be a multiple of 16 other than 224, "
                               f"got {self.size}")
        self._model: Any = None
        self._rope = "not loaded"

    def describe(self) -> dict[str, Any]:
        return {
            "backend": self.name, "cut3r_src": str(self.cut3r_src),
            "checkpoint": str(self.checkpoint), "device": self.device, "size": self.size,
            "settings": "cut3r_512_dpt_4_64", "rope": self._rope,
            "focal": "weiszfeld fit to pts3d_in_self_view, principal point (W//2, H//2)",
        }

    def load(self) -> None:
        """Import CUT3R and load the checkpoint (done by the first `reconstruct`)."""
        if self._model is not None:
            return
        torch = _import_torch()
        dust3r_model, pos_embed = self._import_cut3r()
        self._rope = patch_rope(pos_embed)
        model = dust3r_model.ARCroco3DStereo(
            dust3r_model.ARCroco3DStereoConfig(**CUT3R_512_DPT))
        result = model.load_state_dict(self._state_dict(torch), strict=False)
        if result.missing_keys:
            raise BackendError(
                f"{self.checkpoint}: not a cut3r_512_dpt_4_64 checkpoint, "
                f"{len(result.missing_keys)} weights missing (first {result.missing_keys[0]})")
        self._model = model.to(self.device).eval()

    def reconstruct(self, frames: Iterable[VideoFrame]) -> Iterator[Reconstruction]:
        self.load()
        torch = _import_torch()
        state = None
        for i, frame in enumerate(frames):
            layout = Cut3rLayout.for_frame(frame.rgb.shape[1], frame.rgb.shape[0], self.size)
            # Not around the yield: grad mode is per thread and the caller runs in between.
            with torch.no_grad():
                res, state = self._step(self._view(torch, layout, frame.rgb, i), i, state)
            yield self._reconstruction(frame.frame, layout, res)

    def _step(self, view: dict, i: int, state: tuple | None) -> tuple[dict, tuple]:
        """One view through CUT3R's recurrent update; ``state`` is None for the first."""
        (feat, pos, shape), (init_state, init_mem, state_feat, state_pos, mem) = \
            self._model._forward_encoder([view])
        if state is not None:
            init_state, init_mem, state_feat, state_pos, mem = state
        # The step reads views[i] and starts from the pose token when i == 0.
        index = min(i, 1)
        res, (state_feat, mem) = self._model._forward_decoder_step(
            [view, view], index, feat_i=feat[0], pos_i=pos[0], shape_i=shape[0],
            init_state_feat=init_state, init_mem=init_mem, state_feat=state_feat,
            state_pos=state_pos, mem=mem)
        return res, (init_state, init_mem, state_feat, state_pos, mem)

    def _view(self, torch: Any, layout: Cut3rLayout, rgb: np.ndarray, i: int) -> dict:
        image = layout.to_model_image(np.asarray(rgb, dtype=np.uint8))
        height, width = image.shape[:2]
        img = torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))
        img = (img.float() / 127.5 - 1.0)[None].to(self.device)

        def flag(value: bool) -> Any:
            return torch.tensor([value], device=self.device)

        return {
            "img": img,
            "ray_map": torch.full((1, height, width, 6), torch.nan, device=self.device),
            "true_shape": torch.tensor([[height, width]], dtype=torch.int32,
                                       device=self.device),
            "idx": i, "instance": str(i),
            "camera_pose": torch.eye(4, device=self.device)[None],
            "img_mask": flag(True), "ray_mask": flag(False),
            "update": flag(True), "reset": flag(False),
        }

    def _reconstruction(self, frame: int, layout: Cut3rLayout, res: dict) -> Reconstruction:
        pts = res["pts3d_in_self_view"][0].detach().float().cpu().numpy().astype(np.float64)
        conf = res["conf_self"][0].detach().float().cpu().numpy().astype(np.float64)
        pose = res["camera_pose"][0].detach().float().cpu().numpy().astype(np.float64)
        width, height = layout.model
        if pts.shape != (height, width, 3) or conf.shape != (height, width):
            raise BackendError(f"frame {frame}: CUT3R returned points {pts.shape} and conf "
                               f"{conf.shape} for a {width}x{height} input")
        cam2world = np.eye(4)
        cam2world[:3, :3] = quat_to_matrix(pose[3:7])
        cam2world[:3, 3] = pose[:3]
        pp = (width // 2, height // 2)
        focal = estimate_focal(pts, pp)
        if not np.isfinite(focal) or focal <= 0:
            raise BackendError(f"frame {frame}: CUT3R put no point in front of the camera, "
                               f"so no focal length fits")
        K = np.array([[focal, 0.0, pp[0]], [0.0, focal, pp[1]], [0.0, 0.0, 1.0]])
        return Reconstruction(frame, pts[..., 2].copy(), conf, cam2world, K, layout)

    def _import_cut3r(self) -> tuple[Any, Any]:
        """``dust3r.model`` and croco's ``models.pos_embed`` from this checkout."""
        src = (self.cut3r_src / "src").resolve()
        _forget_other_checkouts(src)
        if str(src) not in sys.path:
            sys.path.insert(0, str(src))
        _loaded_roots.add(src)
        try:
            dust3r_model = importlib.import_module("dust3r.model")
            pos_embed = importlib.import_module("models.pos_embed")
        except ModuleNotFoundError as error:
            if error.name and error.name.split(".")[0] in _CUT3R_MODULES:
                raise BackendError(f"{self.cut3r_src}: CUT3R checkout is incomplete "
                                   f"({error})") from None
            raise BackendError(f"CUT3R needs the Python module {error.name!r}, which is not "
                               f"installed (see CUT3R's requirements.txt)") from None
        except ImportError as error:
            raise BackendError(f"{self.cut3r_src}: cannot import CUT3R: {error}") from None
        for module in (dust3r_model, pos_embed):
            if not all(place.is_relative_to(src) for place in _locations(module)):
                raise BackendError(f"{module.__name__} was imported from {module.__file__}, "
                                   f"not from the CUT3R checkout {self.cut3r_src}")
        return dust3r_model, pos_embed

    def _state_dict(self, torch: Any) -> dict:
        path = self.checkpoint
        try:
            if path.suffix == ".safetensors":
                from safetensors.torch import load_file
                return load_file(path)
            try:
                with torch.serialization.safe_globals([argparse.Namespace]):
                    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
            except pickle.UnpicklingError as refused:
                if not self.trust_checkpoint:
                    reason = str(refused).strip().splitlines()[0][:200]
                    raise BackendError(
                        f"{path}: the checkpoint pickles more than weights ({reason}); load it "
                        "with --trust-checkpoint only if you trust its source, or convert it "
                        "to .safetensors") from None
                checkpoint = torch.load(path, map_location="cpu", weights_only=False)
        except BackendError:
            raise
        except Exception as error:  # whatever makes the file unreadable, one error
            raise BackendError(f"{path}: unreadable CUT3R checkpoint: {error}") from None
        state = checkpoint.get("model", checkpoint) if isinstance(checkpoint, dict) else None
        if not isinstance(state, dict):
            raise BackendError(f"{path}: a CUT3R checkpoint holds a state dict under 'model'")
        return state


def rope2d(tokens: torch.Tensor, positions: torch.Tensor, base: float = 100.0,
           f0: float = 1.0) -> torch.Tensor:
    """2-D rotary embedding of ``tokens (B, heads, N, D)`` at ``positions (B, N, 2)``
    (y, x), as croco's CUDA kernel computes it.

    The first half of the channels rotates with y, the second with x; within a half of
    size d, channel j pairs with j + d/2 and turns by ``pos * f0 / base ** (2j / d)``.
    Angles come straight from the positions, so negative ones work (the pure-torch
    fallback looks them up in a table indexed from 0, and fails).
    """
    import torch

    half = tokens.shape[-1] // 2
    exponent = torch.arange(0, half, 2, device=tokens.device, dtype=torch.float32) / half
    inv_freq = f0 / base ** exponent  # (d/2,)
    parts = []
    for axis, part in enumerate(tokens.chunk(2, dim=-1)):
        angle = positions[..., axis].float()[..., None] * inv_freq  # (B, N, d/2)
        angle = torch.cat((angle, angle), dim=-1)[:, None].to(tokens.dtype)  # (B, 1, N, d)
        first, second = part.chunk(2, dim=-1)
        parts.append(part * angle.cos() + torch.cat((-second, first), dim=-1) * angle.sin())
    return torch.cat(parts, dim=-1)


def _patched_forward(self: Any, tokens: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
    return rope2d(tokens, positions, self.base, getattr(self, "F0", 1.0))


def patch_rope(pos_embed: Any) -> str:
    """Give croco's pure-torch ``RoPE2D`` the `rope2d` forward; leave ``curope`` alone.

    Returns which RoPE runs, for `Cut3rBackend.describe`.
    """
    rope = pos_embed.RoPE2D
    if rope.__module__ != pos_embed.__name__:
        return "curope"  # pos_embed re-exports the CUDA class when the extension is built
    rope.forward = _patched_forward
    return "torch (patched for negative positions)"


def estimate_focal(pts_self: np.ndarray, pp: tuple[float, float], iterations: int = 10
                   ) -> float:
    """The focal length f that best maps the camera-frame points ``(H, W, 3)`` to their
    pixels: it minimises sum |(u, v) - pp - f (x / z, y / z)| over the points in front of
    the camera, by Weiszfeld's reweighting from the least-squares f (CUT3R's demo fits its
    intrinsics the same way). NaN when no point is in front."""
    height, width, _ = pts_self.shape
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    pixels = np.stack([u - pp[0], v - pp[1]], axis=-1).reshape(-1, 2)  # (P, 2)
    pts = pts_self.reshape(-1, 3)
    ok = np.isfinite(pts).all(axis=1) & (pts[:, 2] > 0)
    if not ok.any():
        return float("nan")
    rays = pts[ok, :2] / pts[ok, 2:]  # (P', 2)
    pixels = pixels[ok]
    dot_rp, dot_rr = (rays * pixels).sum(axis=1), (rays * rays).sum(axis=1)
    weights = np.ones(len(rays))
    focal = float("nan")
    for _ in range(iterations + 1):
        focal = float((weights * dot_rp).sum() / (weights * dot_rr).sum())
        residual = np.linalg.norm(pixels - focal * rays, axis=1)
        weights = 1.0 / np.maximum(residual, 1e-8)
    return focal


def _forget_other_checkouts(src: Path) -> None:
    """Drop the modules and path entries of any other checkout loaded before: Python caches
    ``dust3r`` and ``models`` by name, so they would shadow this one's."""
    others = [root for root in _loaded_roots if root != src]
    if not others:
        return
    for name, module in list(sys.modules.items()):
        if name.split(".")[0] in _CUT3R_MODULES and any(
                place.is_relative_to(root) for place in _locations(module) for root in others):
            del sys.modules[name]
    sys.path[:] = [p for p in sys.path
                   if not any(Path(p).resolve().is_relative_to(root) for root in others)]
    _loaded_roots.difference_update(others)


def _locations(module: Any) -> list[Path]:
    """Where a module was loaded from: its file, or a namespace package's folders."""
    places = [module.__file__] if getattr(module, "__file__", None) else []
    places += list(getattr(module, "__path__", None) or [])
    return [Path(place).resolve() for place in places]


def _import_torch() -> Any:
    try:
        import torch
    except ImportError:
        raise BackendError("the cut3r backend needs torch: pip install torch==2.13.0 "
                           "'wildlift[models]'") from None
    return torch
