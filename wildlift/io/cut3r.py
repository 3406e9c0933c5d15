"""The CUT3R demo output folder, and how its pixels map back to the video's.

Layout (CUT3R ``demo.py``; files are numbered by processed view from 0):

- ``camera/<f>.npz``: ``pose`` (4, 4) cam2world (OpenCV) and ``intrinsics`` (3, 3) at
  model resolution;
- ``depth/<f>.npy``: (H, W) camera z of each pixel; ``conf/<f>.npy``: (H, W) >= 1;
- ``color/<f>.png``: the model-resolution input.

CUT3R resizes the long side to 512 and centre-crops to multiples of 16 (a square
becomes 4:3). `Cut3rLayout` is that transform, exactly, in both directions.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from wildlift.errors import InputError

FRAME_NAME = "{:06d}"


@dataclass(frozen=True)
class Cut3rLayout:
    """How a ``width`` x ``height`` frame becomes CUT3R's model input.

    The frame is resized to ``resized`` (w, h) and cropped at ``crop`` (x0, y0) to
    ``model`` (w, h). Pixel centres are at integer coordinates in both images.
    """

    width: int
    height: int
    resized: tuple[int, int]
    crop: tuple[int, int]
    model: tuple[int, int]

    @classmethod
    def for_frame(cls, width: int, height: int, size: int = 512) -> Cut3rLayout:
        if width < 1 or height < 1:
            raise InputError(f"frame size must be positive, got {width}x{height}")
        long_side = max(width, height)
        resized = (int(round(width * size / long_side)), int(round(height * size / long_side)))
        cx, cy = resized[0] // 2, resized[1] // 2
        half_w, half_h = (2 * cx) // 16 * 8, (2 * cy) // 16 * 8
        if resized[0] == resized[1]:
            half_h = 3 * half_w // 4  # CUT3R crops square inputs to 4:3
        return cls(width, height, resized, (cx - half_w, cy - half_h), (2 * half_w, 2 * half_h))

    @property
    def scale(self) -> tuple[float, float]:
        """Resized pixels per original pixel, along x and y."""
        return self.resized[0] / self.width, self.resized[1] / self.height

    def model_to_original(self, uv_model: np.ndarray) -> np.ndarray:
        """Original pixel coordinates (N, 2) of model pixel coordinates (N, 2)."""
        uv = np.asarray(uv_model, dtype=float)
        sx, sy = self.scale
        return np.stack([(uv[..., 0] + self.crop[0] + 0.5) / sx - 0.5,
                         (uv[..., 1] + self.crop[1] + 0.5) / sy - 0.5], axis=-1)

    def original_to_model(self, uv_original: np.ndarray) -> np.ndarray:
        """Model pixel coordinates (N, 2) of original pixel coordinates (N, 2)."""
        uv = np.asarray(uv_original, dtype=float)
        sx, sy = self.scale
        return np.stack([(uv[..., 0] + 0.5) * sx - 0.5 - self.crop[0],
                         (uv[..., 1] + 0.5) * sy - 0.5 - self.crop[1]], axis=-1)

    def model_intrinsics(self, K_original: np.ndarray) -> np.ndarray:
        """The intrinsics (3, 3) of the model image that the original ``K`` implies."""
        sx, sy = self.scale
        K = np.array(K_original, dtype=float)
        out = np.eye(3)
        out[0, 0], out[1, 1] = K[0, 0] * sx, K[1, 1] * sy
        out[0, 2] = (K[0, 2] + 0.5) * sx - 0.5 - self.crop[0]
        out[1, 2] = (K[1, 2] + 0.5) * sy - 0.5 - self.crop[1]
        return out

    def original_intrinsics(self, K_model: np.ndarray) -> np.ndarray:
        """The intrinsics (3, 3) at the original resolution that the model's ``K`` implies
        (the inverse of `model_intrinsics`)."""
        sx, sy = self.scale
        K = np.array(K_model, dtype=float)
        out = np.eye(3)
        out[0, 0], out[1, 1] = K[0, 0] / sx, K[1, 1] / sy
        out[0, 2] = (K[0, 2] + 0.5 + self.crop[0]) / sx - 0.5
        out[1, 2] = (K[1, 2] + 0.5 + self.crop[1]) / sy - 0.5
        return out

    def source_pixels(self) -> np.ndarray:
        """For each model pixel (row-major, H' * W'), the flat index (row * width + col) of
        the original pixel nearest its centre: a mask at video resolution indexed by this
        gives the mask at model resolution."""
        w, h = self.model
        grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 2)
        uv = np.rint(self.model_to_original(grid)).astype(np.int64)
        u = np.clip(uv[:, 0], 0, self.width - 1)
        v = np.clip(uv[:, 1], 0, self.height - 1)
        return v * self.width + u

    def to_model_image(self, rgb: np.ndarray) -> np.ndarray:
        """The model input (H', W', 3) of a frame (H, W, 3): resize (Lanczos when
        shrinking, cubic when enlarging, as CUT3R does) and centre-crop."""
        shrinking = max(self.resized) < max(self.width, self.height)
        resized = cv2.resize(rgb, self.resized,
                             interpolation=cv2.INTER_LANCZOS4 if shrinking else cv2.INTER_CUBIC)
        x0, y0 = self.crop
        return resized[y0:y0 + self.model[1], x0:x0 + self.model[0]]


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """An uncompressed .npz that np.load reads, with fixed zip timestamps: the same
    arrays give the same bytes (np.savez stamps the current time)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED) as archive:
        for name, array in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            archive.writestr(info, member.getvalue())
    path.write_bytes(buffer.getvalue())


@dataclass(frozen=True)
class Cut3rFrame:
    """One processed view: ``cam2world (4, 4)``, ``K (3, 3)`` at model resolution,
    ``depth (H, W)`` camera z, ``conf (H, W)``."""

    cam2world: np.ndarray
    K: np.ndarray
    depth: np.ndarray
    conf: np.ndarray


def write_frame(folder: Path, index: int, frame: Cut3rFrame, color: np.ndarray | None = None
                ) -> None:
    """Write view ``index`` in CUT3R's demo layout (folders made as needed)."""
    name = FRAME_NAME.format(index)
    for sub in ("camera", "depth", "conf", "color"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    write_npz(folder / "camera" / f"{name}.npz",
              {"pose": frame.cam2world.astype(np.float32),
               "intrinsics": frame.K.astype(np.float32)})
    np.save(folder / "depth" / f"{name}.npy", frame.depth.astype(np.float32))
    np.save(folder / "conf" / f"{name}.npy", frame.conf.astype(np.float32))
    if color is not None:
        cv2.imwrite(str(folder / "color" / f"{name}.png"), cv2.cvtColor(color, cv2.COLOR_RGB2BGR))


def frame_indices(folder: Path) -> list[int]:
    """The view numbers present in ``camera/``, sorted."""
    camera = Path(folder) / "camera"
    if not camera.is_dir():
        raise InputError(f"{folder}: not a CUT3R output folder (no camera/ inside)")
    out = []
    for path in camera.glob("*.npz"):
        if not path.stem.isdigit():
            raise InputError(f"{path}: CUT3R camera files are named by view number")
        out.append(int(path.stem))
    return sorted(out)


def read_frame(folder: Path, index: int) -> Cut3rFrame:
    """Read view ``index``; a missing or malformed file is an `InputError`."""
    name = FRAME_NAME.format(index)
    folder = Path(folder)
    try:
        with np.load(folder / "camera" / f"{name}.npz") as camera:
            pose, K = np.asarray(camera["pose"], float), np.asarray(camera["intrinsics"], float)
        depth = np.load(folder / "depth" / f"{name}.npy")
        conf = np.load(folder / "conf" / f"{name}.npy")
    except (OSError, KeyError, ValueError) as error:
        raise InputError(f"{folder}: view {name} is unreadable: {error}") from None
    if pose.shape != (4, 4) or K.shape != (3, 3):
        raise InputError(f"{folder}: view {name} has pose {pose.shape} and intrinsics {K.shape}")
    if depth.ndim != 2 or depth.shape != conf.shape:
        raise InputError(f"{folder}: view {name} has depth {depth.shape} and conf {conf.shape}")
    # NaN depth pixels are skipped by the lift, but a NaN camera would silently empty
    # every cluster of the frame.
    if not (np.isfinite(pose).all() and np.isfinite(K).all()):
        raise InputError(f"{folder}: view {name} has a pose or intrinsics that are not finite")
    if not np.issubdtype(depth.dtype, np.floating) or not np.issubdtype(conf.dtype, np.floating):
        raise InputError(f"{folder}: view {name} has depth {depth.dtype} and conf {conf.dtype}, "
                         "not floating point")
    return Cut3rFrame(pose, K, depth, conf)
