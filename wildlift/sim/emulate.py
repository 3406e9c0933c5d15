"""Emulators that degrade exact ground truth the way the real models do.

`ReconstructionEmulator` imitates CUT3R on aerial video: a world anchored at the first
camera with an unknown global scale, depth error that is a share of the distance, slow
drift of scale and pose over the sequence, a per-frame scale inconsistency, an error in
the estimated focal length, depth smeared across discontinuities and a confidence map
that is low where those errors are large. Three presets (`PRESETS`) say how much of
each; ``docs/emulation.md`` sets out the evidence for every parameter:

- ``realistic`` (the default) follows what is published of CUT3R and its family.
  CUT3R's own tables (Wang et al., CVPR 2025, arXiv 2501.12387, Tables 1-3) give video
  depth AbsRel / delta<1.25 of 0.078 / 93.7 % (Bonn) and 0.118 / 88.1 % (KITTI) after
  per-sequence scale, i.e. sigma_log of about 0.11-0.14 in all, relative to distance (not
  growing with d squared), and pose RPE rotation of 0.47-0.62 degrees. Its DPT head works
  on 16 px tokens upsampled bilinearly, so the output is smooth (FlashDepth, arXiv
  2504.07093: "blurry depth"; Fin3R, arXiv 2511.22429); DUSt3R-family models put points
  between foreground and background at discontinuities, a ramp rather than random pixels;
  confidence is 1 + exp(x) >= 1 and, by its loss C * err - 0.2 log C, near 0.2 / err.
  How the total error splits between frame-wide and object-scale parts is not published,
  and no figure exists for drone ranges (20-90 m): those splits are guesses, named so.
- ``harsh``, the emulator's first settings unchanged (so every earlier figure can be
  reproduced): noise 1 % of d * (d / 50 m), 60 % of it blurred over 6 px, flying pixels on
  60 % of the edge pixels, confidence falling with distance.
- ``clean``: no depth error, no edges, no drift, no focal error: the upper bound of what
  fitting can do.

`SegmentationEmulator` imitates Grounded-SAM-2: masks whose boundaries wander by a pixel
or two and hug the body (thin legs vanish), animals missed when mostly hidden or too
small, random dropouts, occasional false positives on bushes and trees, and one merged
mask when two animals overlap heavily (the small-herd failure), each with SAM's
predicted-IoU score.

Both are seeded; their settings are frozen dataclasses whose defaults are named here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from wildlift.errors import InputError
from wildlift.geometry import axis_angle_to_matrix, invert_pose, pixel_rays
from wildlift.io import rle
from wildlift.io.cut3r import Cut3rFrame, Cut3rLayout
from wildlift.io.gsam2 import Detection
from wildlift.sim.render import ANIMAL_BASE, VEGETATION_BASE

CONFIDENCE_MODES = ("error", "distance")


@dataclass(frozen=True)
class ReconstructionSettings:
    """How the emulated reconstruction departs from the truth (defaults: ``realistic``).

    Depth at true depth d (metres) becomes, before the global and per-frame scale,
    ``d * (1 + white_noise * n_white + patch_noise * n_patch) * exp(field)`` plus the
    harsh preset's ``depth_noise * d * (d / noise_reference_m) * n_harsh``: n_white is
    white, n_patch unit noise correlated over ``patch_correlation_px`` model pixels and
    ``field`` a log-depth field of standard deviation ``field_sigma_log`` correlated over
    ``field_correlation_px``, AR(1) in time with ``field_rho`` per frame. A correlation
    length is the lag at which the autocorrelation falls to 1/e. Across every depth
    discontinuity (a relative jump over ``edge_threshold`` between neighbours) the depth
    is blurred with a Gaussian of ``edge_blur_px``: the band of pixels within two sigma
    of the jump holds points between foreground and background, with confidence drawn
    uniformly from ``edge_confidence``. ``flying_fraction`` of the edge pixels instead get
    a random depth between near and far (the harsh preset's model).

    Confidence (``confidence``): "error" is ``confidence_alpha * mean depth / |3D error|``
    of the error actually drawn, times a lognormal of ``confidence_spread``; "distance"
    (harsh) falls with distance and at edges. Both are clipped to [1, ``max_confidence``].

    Scale and pose drift are random walks per frame (``scale_drift`` in log scale,
    ``rotation_drift_deg``, ``translation_drift`` as a share of the mean range);
    ``scale_jitter`` is an independent log-scale error per frame; the global scale is drawn
    log-uniformly from ``scale_range`` unless ``scale`` is given; ``focal_error`` is the
    std of the sequence's relative focal error. ``preset`` names the preset these
    settings came from (recorded with every run).
    """

    preset: str = "realistic"
    model_size: int = 512
    scale: float | None = None
    scale_range: tuple[float, float] = (0.5, 2.0)  # guess: CUT3R's scale is near metric
    white_noise: float = 0.001  # guess: the 16 px tokens leave little per-pixel noise
    patch_noise: float = 0.005  # guess: the object-scale part of the total error
    patch_correlation_px: float = 16.0  # evidence: DPT head on 16 px tokens
    field_sigma_log: float = 0.05  # guess: the frame-wide part, within sigma_log 0.11-0.14
    field_correlation_px: float = 256.0  # guess: "frame-wide", half the model width
    field_rho: float = 0.95  # guess: a recurrent state changes slowly frame to frame
    depth_noise: float = 0.0
    noise_reference_m: float = 50.0
    noise_smoothness: float = 0.6
    edge_threshold: float = 0.04
    edge_blur_px: float = 1.25  # evidence: a ramp, 1-1.5 px at 512 px (qualitative)
    edge_confidence: tuple[float, float] = (1.0, 1.5)  # evidence: under the demo's 1.5
    flying_fraction: float = 0.0
    confidence: str = "error"
    confidence_alpha: float = 0.2  # evidence: alpha of CUT3R's confidence loss
    confidence_spread: float = 0.3  # guess
    max_confidence: float = 50.0  # guess
    scale_drift: float = 0.0015  # guess: drift shows after 20-100 frames
    scale_jitter: float = 0.03  # inference: KITTI video 0.118 vs single frame 0.092
    rotation_drift_deg: float = 0.1  # evidence: RPE rotation 0.47-0.62 deg per pair
    translation_drift: float = 0.0005  # guess
    focal_error: float = 0.05  # guess: intrinsics are solved from the pointmap
    sky_depth_factor: float = 3.0  # sky depth, in units of the farthest ground depth

    def __post_init__(self) -> None:
        if self.confidence not in CONFIDENCE_MODES:
            raise InputError(f"confidence must be one of {', '.join(CONFIDENCE_MODES)}, got "
                             f"{self.confidence!r}")
        if not 0.0 <= self.field_rho <= 1.0:
            raise InputError(f"field_rho must be in [0, 1], got {self.field_rho}")
        for name in ("white_noise", "patch_noise", "field_sigma_log", "depth_noise",
                     "edge_blur_px", "scale_drift", "scale_jitter", "rotation_drift_deg",
                     "translation_drift", "focal_error"):
            if getattr(self, name) < 0:
                raise InputError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.field_sigma_log > 0 and self.field_correlation_px <= 0:
            raise InputError("field_correlation_px must be > 0")
        if self.patch_noise > 0 and self.patch_correlation_px <= 0:
            raise InputError("patch_correlation_px must be > 0")

    @classmethod
    def from_dict(cls, document: Mapping[str, Any]) -> ReconstructionSettings:
        """Settings recorded by `settings_dict`, on top of their preset's (a name that is
        not a preset's: the realistic ones). A record without ``preset`` was written
        before the presets existed, with the ``harsh`` settings as defaults."""
        base = PRESETS.get(document.get("preset", "harsh"), PRESETS["realistic"])
        fields = {f.name for f in dataclasses.fields(cls)}
        known = {k: tuple(v) if isinstance(v, list) else v for k, v in document.items()
                 if k in fields}
        if isinstance(known.get("model_size"), tuple):  # scene.json before the presets
            del known["model_size"]
        return dataclasses.replace(base, **known)


PRESETS: dict[str, ReconstructionSettings] = {
    "realistic": ReconstructionSettings(),
    "harsh": ReconstructionSettings(
        preset="harsh", scale_range=(0.2, 5.0), white_noise=0.0, patch_noise=0.0,
        field_sigma_log=0.0, depth_noise=0.01, edge_blur_px=0.0, flying_fraction=0.6,
        confidence="distance", max_confidence=30.0, scale_jitter=0.0,
        rotation_drift_deg=0.02, focal_error=0.03),
    "clean": ReconstructionSettings(
        preset="clean", white_noise=0.0, patch_noise=0.0, field_sigma_log=0.0,
        edge_blur_px=0.0, scale_drift=0.0, scale_jitter=0.0, rotation_drift_deg=0.0,
        translation_drift=0.0, focal_error=0.0),
}
"""The named reconstruction settings (``wildlift sim --reconstruction PRESET``)."""


def reconstruction_preset(name: str) -> ReconstructionSettings:
    """The preset called ``name``."""
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(f"unknown reconstruction preset {name!r}; known: "
                         f"{', '.join(PRESETS)}") from None


def scene_reconstruction(document: Mapping[str, Any]) -> ReconstructionSettings:
    """The reconstruction settings a flight's ``scene.json`` was simulated with. Flights
    from before the presets recorded no preset (and wrote the drawn focal error over its
    std): they were made with the ``harsh`` settings."""
    recorded = document.get("reconstruction", {})
    if "preset" not in recorded:
        return PRESETS["harsh"]
    return ReconstructionSettings.from_dict(recorded)


FIELD_CELL_PX = 32  # grid spacing of the frame-wide field, model pixels


@dataclass(frozen=True)
class ReconstructionTruth:
    """What the emulator did, per frame (F,): the true ``scale (F,)`` (reconstruction units
    per metre of depth), ``recon_from_world (F, 4, 4)`` (the similarity taking world points
    to that frame's reconstruction), the relative ``focal_error`` of the sequence, and the
    frame-wide log-depth field on its grid, ``depth_field (F, GH, GW)`` (None when off),
    node (i, j) at model pixel ((j - 1) * FIELD_CELL_PX, (i - 1) * FIELD_CELL_PX)."""

    scale: np.ndarray
    recon_from_world: np.ndarray
    focal_error: float
    depth_field: np.ndarray | None = None

    def field_at(self, frame: int, uv_model: np.ndarray) -> np.ndarray:
        """The log-depth field (N,) of ``frame`` at model pixel coordinates (N, 2)."""
        uv = np.asarray(uv_model, dtype=float).reshape(-1, 2)
        if self.depth_field is None:
            return np.zeros(len(uv))
        return _bilinear(self.depth_field[frame], uv)


def view_intrinsics(K_model: np.ndarray, focal_error: float, layout: Cut3rLayout
                    ) -> np.ndarray:
    """The intrinsics (3, 3) the emulated reconstruction reports, from the true model
    intrinsics: the focal length off by ``focal_error``, the principal point at the
    centre (as CUT3R puts it)."""
    K = np.array(K_model, dtype=float)
    K[0, 0] *= 1 + focal_error
    K[1, 1] *= 1 + focal_error
    w, h = layout.model
    K[0, 2], K[1, 2] = w // 2, h // 2
    return K


def view_pose(recon_from_world: np.ndarray, cam2world: np.ndarray) -> np.ndarray:
    """The camera pose (4, 4) the emulated reconstruction reports: the true pose carried
    by the frame's similarity, its scale taken off the rotation block (a pose is rigid)."""
    pose = np.asarray(recon_from_world, dtype=float) @ np.asarray(cam2world, dtype=float)
    pose[:3, :3] /= np.cbrt(np.linalg.det(pose[:3, :3]))
    return pose


def frame_wide_points(points_world: np.ndarray, frame: int, truth: ReconstructionTruth, *,
                      cam2world: np.ndarray, K: np.ndarray, layout: Cut3rLayout
                      ) -> np.ndarray:
    """Where the emulated reconstruction of ``frame`` puts world points (N, 3), counting
    only its frame-wide distortion: each point's depth through the frame's scale and
    depth field at its projection, unprojected with the reported intrinsics and pose.
    The white and patch-scale noise and the edge ramps, local errors a person sees
    through, are left out. ``cam2world (4, 4)`` and ``K (3, 3)`` are the frame's true
    camera at video resolution. Returns the points (N, 3) in the reconstruction."""
    points = np.asarray(points_world, dtype=float).reshape(-1, 3)
    world2cam = invert_pose(cam2world)
    cam = points @ world2cam[:3, :3].T + world2cam[:3, 3]
    z = cam[:, 2]
    if np.any(z <= 0):
        raise InputError(f"frame {frame}: points behind the camera have no depth")
    uv_original = (cam[:, :2] / z[:, None]) * np.diag(K)[:2] + K[:2, 2]
    uv_model = layout.original_to_model(uv_original)
    depth = z * np.exp(truth.field_at(frame, uv_model)) * truth.scale[frame]
    K_view = view_intrinsics(layout.model_intrinsics(K), truth.focal_error, layout)
    rays = np.column_stack([uv_model, np.ones(len(uv_model))]) @ np.linalg.inv(K_view).T
    pose = view_pose(truth.recon_from_world[frame], cam2world)
    return (rays * depth[:, None]) @ pose[:3, :3].T + pose[:3, 3]


def _bilinear(grid: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``grid (GH, GW)`` sampled at model pixels ``uv (N, 2)`` (clamped to the grid)."""
    gh, gw = grid.shape
    x = np.clip(uv[:, 0] / FIELD_CELL_PX + 1.0, 0.0, gw - 1.0)
    y = np.clip(uv[:, 1] / FIELD_CELL_PX + 1.0, 0.0, gh - 1.0)
    j0 = np.minimum(np.floor(x).astype(int), gw - 2)
    i0 = np.minimum(np.floor(y).astype(int), gh - 2)
    tx, ty = x - j0, y - i0
    top = grid[i0, j0] * (1 - tx) + grid[i0, j0 + 1] * tx
    bottom = grid[i0 + 1, j0] * (1 - tx) + grid[i0 + 1, j0 + 1] * tx
    return top * (1 - ty) + bottom * ty


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma: float) -> np.ndarray:
    """Unit-variance spatially correlated noise."""
    white = rng.standard_normal(shape).astype(np.float32)
    smooth = cv2.GaussianBlur(white, (0, 0), sigma)
    return smooth / max(float(smooth.std()), 1e-6)


def _field_sequence(rng: np.random.Generator, n: int, model: tuple[int, int],
                    settings: ReconstructionSettings) -> np.ndarray:
    """The frame-wide log-depth field of every frame on its grid (n, GH, GW).

    White noise on a grid with a margin of three blur sigmas, blurred with the Gaussian
    whose 1/e correlation length is ``field_correlation_px`` (sigma = length / 2) and
    divided by that kernel's own gain, so each node has unit variance; frames follow an
    AR(1) with ``field_rho``, which keeps the variance.
    """
    w, h = model
    sigma_cells = settings.field_correlation_px / 2 / FIELD_CELL_PX
    margin = int(np.ceil(3 * sigma_cells))
    gw, gh = int(np.ceil(w / FIELD_CELL_PX)) + 3, int(np.ceil(h / FIELD_CELL_PX)) + 3
    kernel = cv2.getGaussianKernel(2 * margin + 1, sigma_cells).ravel()
    gain = float(np.sum(kernel ** 2))  # the variance of blurred unit noise, per axis
    rho = settings.field_rho
    out = np.empty((n, gh, gw))
    state = np.zeros((gh, gw))
    for i in range(n):
        white = rng.standard_normal((gh + 2 * margin, gw + 2 * margin))
        blurred = cv2.sepFilter2D(white, cv2.CV_64F, kernel, kernel,
                                  borderType=cv2.BORDER_REFLECT)
        unit = blurred[margin:margin + gh, margin:margin + gw] / gain
        state = unit if i == 0 else rho * state + np.sqrt(1 - rho * rho) * unit
        out[i] = settings.field_sigma_log * state
    return out


def depth_edges(depth: np.ndarray, threshold: float) -> np.ndarray:
    """Pixels (H, W) bool whose 4-neighbourhood holds a relative depth jump > threshold."""
    log_d = np.log(np.maximum(depth, 1e-6))
    edge = np.zeros(depth.shape, dtype=bool)
    dx = np.abs(np.diff(log_d, axis=1)) > threshold
    dy = np.abs(np.diff(log_d, axis=0)) > threshold
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    return edge


def edge_band(edges: np.ndarray, blur_px: float) -> np.ndarray:
    """Pixels (H, W) bool within two blur sigmas of a depth discontinuity, where the ramp
    moves a point by more than ~2 % of the jump: ``edges`` are the pixels on either side
    of one, half a pixel from it."""
    radius = int(np.floor(2 * blur_px - 0.5))
    if radius < 1:
        return edges.copy()
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(edges.astype(np.uint8), disk).astype(bool)


class ReconstructionEmulator:
    """Turns true cameras and depth into CUT3R-like views, frame by frame."""

    def __init__(self, settings: ReconstructionSettings, rng: np.random.Generator, *,
                 cam2world: np.ndarray, K: np.ndarray, width: int, height: int) -> None:
        """``cam2world (F, 4, 4)`` and ``K (F, 3, 3)`` are the true cameras of the video."""
        self.settings = settings
        self.rng = rng
        self.layout = Cut3rLayout.for_frame(width, height, settings.model_size)
        n = len(cam2world)
        lo, hi = settings.scale_range
        scale = settings.scale if settings.scale is not None else float(
            np.exp(rng.uniform(np.log(lo), np.log(hi))))
        self.focal_error = float(rng.normal(0.0, settings.focal_error))
        # Random walks, anchored at zero on the first frame (CUT3R's world is its first view).
        log_scale = np.concatenate([[0.0], np.cumsum(rng.normal(0, settings.scale_drift, n - 1))])
        rot_steps = rng.normal(0, np.radians(settings.rotation_drift_deg), (n - 1, 3))
        eye = cam2world[:, :3, 3]
        mean_range = float(np.mean(np.linalg.norm(eye - eye[0], axis=1))) + 1.0
        trans_steps = rng.normal(0, settings.translation_drift * mean_range * scale, (n - 1, 3))
        # Drawn after the first settings' draws, and only when on, so that the harsh
        # preset reproduces the emulator's earlier output exactly.
        if settings.scale_jitter > 0 and n > 1:
            log_scale[1:] += rng.normal(0, settings.scale_jitter, n - 1)
        self.depth_field = (_field_sequence(rng, n, self.layout.model, settings)
                            if settings.field_sigma_log > 0 else None)
        drift = np.tile(np.eye(4), (n, 1, 1))
        for i in range(1, n):
            step = np.eye(4)
            angle = np.linalg.norm(rot_steps[i - 1])
            if angle > 0:
                step[:3, :3] = axis_angle_to_matrix(rot_steps[i - 1] / angle, angle)
            step[:3, 3] = trans_steps[i - 1]
            drift[i] = step @ drift[i - 1]
        anchor = invert_pose(cam2world[0])
        similarity = np.diag([scale, scale, scale, 1.0]) @ anchor
        self.recon_from_world = drift @ similarity
        self.depth_scale = scale * np.exp(log_scale)
        self.K_model_true = np.array([self.layout.model_intrinsics(k) for k in K])
        self._sources = self.layout.source_pixels()
        self.cam2world = cam2world
        self._field_pixels = None  # every model pixel (H' * W', 2), once the field needs it

    def truth(self) -> ReconstructionTruth:
        field = None if self.depth_field is None else self.depth_field.copy()
        return ReconstructionTruth(self.depth_scale.copy(), self.recon_from_world.copy(),
                                   self.focal_error, field)

    def view_K(self, index: int) -> np.ndarray:
        """The model intrinsics (3, 3) the reconstruction reports for frame ``index``."""
        return view_intrinsics(self.K_model_true[index], self.focal_error, self.layout)

    def view_cam2world(self, index: int) -> np.ndarray:
        """The camera pose (4, 4) the reconstruction reports for frame ``index``."""
        return view_pose(self.recon_from_world[index], self.cam2world[index])

    def model_depth(self, depth_original: np.ndarray) -> np.ndarray:
        """True depth (H', W') at model pixels: the original pixel nearest each model pixel's
        centre (no blending, so edges stay sharp until the emulator blurs them)."""
        w, h = self.layout.model
        return depth_original.ravel()[self._sources].reshape(h, w)

    def frame(self, index: int, depth_original: np.ndarray) -> tuple[Cut3rFrame, dict]:
        """The emulated view of frame ``index`` from its true depth (H, W) (inf = sky).

        Returns the view and what was done to it for tests and evaluation: ``edges`` and
        ``band`` (the ramp's pixels), ``flying``, ``sigma`` (the harsh noise's std), ``sky``,
        ``true_depth`` and the parts of the relative error, ``white``, ``patch`` (shares of
        d) and ``log_field``.
        """
        s = self.settings
        rng = self.rng
        true_depth = self.model_depth(depth_original).astype(np.float64)
        sky = ~np.isfinite(true_depth)
        ground_max = float(true_depth[~sky].max()) if np.any(~sky) else 100.0
        filled = np.where(sky, ground_max * s.sky_depth_factor, true_depth)
        shape = filled.shape
        sigma = s.depth_noise * filled * (filled / s.noise_reference_m)
        depth = filled
        if s.depth_noise > 0:
            smooth = _smooth_noise(rng, shape, 6.0)
            white = rng.standard_normal(shape)
            mix = s.noise_smoothness
            depth = filled + sigma * (np.sqrt(mix) * smooth + np.sqrt(1 - mix) * white)
        patch = (s.patch_noise * _smooth_noise(rng, shape, s.patch_correlation_px / 2)
                 if s.patch_noise > 0 else np.zeros(shape))
        white = (s.white_noise * rng.standard_normal(shape) if s.white_noise > 0
                 else np.zeros(shape))
        log_field = np.zeros(shape)
        if self.depth_field is not None:
            if self._field_pixels is None:
                w, h = self.layout.model
                grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 2)
                self._field_pixels = grid.astype(float)
            log_field = _bilinear(self.depth_field[index], self._field_pixels).reshape(shape)
        if s.patch_noise > 0 or s.white_noise > 0 or self.depth_field is not None:
            depth = depth * (1 + patch + white) * np.exp(log_field)
        jumps = depth_edges(filled, s.edge_threshold)
        edges = jumps & ~sky
        band = np.zeros(shape, dtype=bool)
        if s.edge_blur_px > 0:
            band = edge_band(jumps, s.edge_blur_px) & ~sky
            ramp = cv2.GaussianBlur(depth, (0, 0), s.edge_blur_px)
            depth = np.where(band, ramp, depth)
        flying = np.zeros(shape, dtype=bool)
        if s.flying_fraction > 0:
            flying = edges & (rng.random(shape) < s.flying_fraction)
        if np.any(flying):
            near = cv2.erode(filled.astype(np.float32), np.ones((3, 3), np.uint8))
            far = cv2.dilate(filled.astype(np.float32), np.ones((3, 3), np.uint8))
            alpha = rng.uniform(0.2, 0.8, shape)
            depth = np.where(flying, near + alpha * (far - near), depth)
        depth = np.maximum(depth, 1e-3 * filled) * self.depth_scale[index]

        if s.confidence == "distance":
            falloff = 1.0 / (1.0 + (filled / (2 * s.noise_reference_m)) ** 2)
            conf = 1.0 + (s.max_confidence - 1.0) * falloff * rng.uniform(0.85, 1.0, shape)
            conf = np.where(edges, 1.0 + 0.15 * (conf - 1.0), conf)
        else:
            conf = self._error_confidence(index, depth, filled, sky)
            if np.any(band):
                lo, hi = s.edge_confidence
                conf = np.where(band, rng.uniform(lo, hi, shape), conf)
        conf = np.where(sky, 1.0 + 0.05 * rng.random(shape), conf)

        view = Cut3rFrame(cam2world=self.view_cam2world(index), K=self.view_K(index),
                          depth=depth.astype(np.float32), conf=conf.astype(np.float32))
        return view, {"edges": edges, "band": band, "flying": flying, "sigma": sigma,
                      "sky": sky, "true_depth": true_depth, "white": white, "patch": patch,
                      "log_field": log_field}

    def _error_confidence(self, index: int, depth: np.ndarray, filled: np.ndarray,
                          sky: np.ndarray) -> np.ndarray:
        """CUT3R's loss makes confidence about alpha / error, the error in units of the
        scene's mean distance: here of the error actually drawn, along each pixel's ray."""
        s = self.settings
        expected = filled * self.depth_scale[index]
        w, h = self.layout.model
        ray_norm = np.linalg.norm(pixel_rays(self.K_model_true[index], w, h), axis=-1)
        error = np.abs(depth - expected) * ray_norm
        mean = float(expected[~sky].mean()) if np.any(~sky) else float(expected.mean())
        spread = np.exp(s.confidence_spread * self.rng.standard_normal(depth.shape))
        with np.errstate(divide="ignore"):
            conf = s.confidence_alpha * mean / error * spread
        return np.clip(conf, 1.0, s.max_confidence)


def pointmap(view: Cut3rFrame) -> np.ndarray:
    """World points (H, W, 3) of a view: its depth unprojected with its own K and pose."""
    h, w = view.depth.shape
    rays = pixel_rays(view.K, w, h)
    cam = rays * view.depth[..., None]
    return cam @ view.cam2world[:3, :3].T + view.cam2world[:3, 3]


@dataclass(frozen=True)
class SegmentationSettings:
    """How the emulated segmentation departs from the true visible masks.

    A boundary moves by smooth noise of ``boundary_jitter`` pixels (std) after eroding
    ``erosion`` pixels. An animal showing less than ``min_visible_fraction`` of itself is
    missed with probability ``miss_when_hidden``; one under ``min_area`` pixels is always
    missed; any other is dropped with probability ``dropout``. Two detections whose boxes
    overlap with IoU above ``merge_iou`` come back as one mask with probability
    ``merge_probability``. False positives arrive at ``false_positive_rate`` per frame.
    """

    prompt: tuple[str, ...] | None = None
    boundary_jitter: float = 0.8
    erosion: float = 0.6
    min_visible_fraction: float = 0.3
    miss_when_hidden: float = 0.9
    min_area: int = 12
    dropout: float = 0.03
    merge_iou: float = 0.3
    merge_probability: float = 0.5
    false_positive_rate: float = 0.03


@dataclass(frozen=True)
class EmulatedDetection:
    """A detection and where it came from: ``kind`` is "true", "merged" or
    "false_positive"; ``track_ids`` the animals whose pixels it covers."""

    detection: Detection
    kind: str
    track_ids: tuple[int, ...]


def _box_iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    x1, y1 = max(a[0], b[0]), max(a[1], b[1])
    x2, y2 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _bbox(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return None
    return float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)


class SegmentationEmulator:
    """Turns true visible masks into Grounded-SAM-2-like detections, frame by frame."""

    def __init__(self, settings: SegmentationSettings, rng: np.random.Generator) -> None:
        self.settings = settings
        self.rng = rng

    def jitter(self, mask: np.ndarray) -> np.ndarray:
        """The mask with its boundary eroded and wandering (H, W) bool."""
        s = self.settings
        pad = int(np.ceil(s.erosion + 4 * s.boundary_jitter)) + 2
        box = _bbox(mask)
        if box is None:
            return mask.copy()
        x0, y0 = max(int(box[0]) - pad, 0), max(int(box[1]) - pad, 0)
        x1, y1 = min(int(box[2]) + pad, mask.shape[1]), min(int(box[3]) + pad, mask.shape[0])
        crop = mask[y0:y1, x0:x1].astype(np.uint8)
        # Signed distance to the boundary (positive inside), measured between pixel centres.
        inside = cv2.distanceTransform(crop, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        outside = cv2.distanceTransform(1 - crop, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        signed = np.where(crop > 0, inside, 1.0 - outside)
        if s.boundary_jitter > 0:
            signed = signed + s.boundary_jitter * _smooth_noise(self.rng, crop.shape, 2.0)
        out = np.zeros_like(mask, dtype=bool)
        out[y0:y1, x0:x1] = signed > s.erosion
        return out

    def frame(self, labels: np.ndarray, visible_fraction: dict[int, float],
              class_of: dict[int, str]) -> list[EmulatedDetection]:
        """Detections of one frame from its instance map (H, W) of render labels."""
        s = self.settings
        rng = self.rng
        prompt = s.prompt if s.prompt is not None else tuple(sorted(set(class_of.values())))
        kept: list[tuple[int, np.ndarray]] = []
        for track_id in sorted(visible_fraction):
            if class_of[track_id] not in prompt:
                continue
            truth = labels == ANIMAL_BASE + track_id
            area = int(truth.sum())
            if area == 0:
                continue
            u = rng.random()
            if area < s.min_area:
                continue
            if visible_fraction[track_id] < s.min_visible_fraction and u < s.miss_when_hidden:
                continue
            if visible_fraction[track_id] >= s.min_visible_fraction and u < s.dropout:
                continue
            mask = self.jitter(truth)
            if mask.any():
                kept.append((track_id, mask))

        out: list[EmulatedDetection] = []
        used: set[int] = set()
        boxes = {tid: _bbox(mask) for tid, mask in kept}
        for i, (tid_a, mask_a) in enumerate(kept):
            if tid_a in used:
                continue
            partner = None
            for tid_b, mask_b in kept[i + 1:]:
                if tid_b in used or class_of[tid_b] != class_of[tid_a]:
                    continue
                if _box_iou(boxes[tid_a], boxes[tid_b]) > s.merge_iou:
                    partner = (tid_b, mask_b)
                    break
            if partner is not None and rng.random() < s.merge_probability:
                merged = mask_a | partner[1]
                used |= {tid_a, partner[0]}
                score = float(np.clip(rng.normal(0.72, 0.06), 0, 1))
                out.append(EmulatedDetection(
                    Detection(class_of[tid_a], _bbox(merged), rle.encode(merged), score),
                    "merged", tuple(sorted((tid_a, partner[0])))))
                continue
            used.add(tid_a)
            fraction = visible_fraction[tid_a]
            score = float(np.clip(rng.normal(0.93, 0.03) * (0.6 + 0.4 * min(fraction, 1.0)), 0,
                                  1))
            out.append(EmulatedDetection(
                Detection(class_of[tid_a], boxes[tid_a], rle.encode(mask_a), score),
                "true", (tid_a,)))

        for _ in range(rng.poisson(s.false_positive_rate)):
            fake = self._false_positive(labels)
            if fake is not None and prompt:
                score = float(np.clip(rng.normal(0.55, 0.1), 0, 1))
                name = prompt[int(rng.integers(len(prompt)))]
                out.append(EmulatedDetection(Detection(name, _bbox(fake), rle.encode(fake), score),
                                             "false_positive", ()))
        return out

    def _false_positive(self, labels: np.ndarray) -> np.ndarray | None:
        """A bush or tree crown taken for an animal, else an animal-sized blob of ground."""
        rng = self.rng
        plants = np.unique(labels[(labels >= VEGETATION_BASE) & (labels < ANIMAL_BASE)])
        if len(plants):
            mask = labels == plants[int(rng.integers(len(plants)))]
            if mask.sum() >= self.settings.min_area:
                return mask
        h, w = labels.shape
        mask = np.zeros((h, w), dtype=np.uint8)
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        axes = (int(rng.integers(4, max(5, w // 30))), int(rng.integers(3, max(4, h // 30))))
        cv2.ellipse(mask, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        return mask.astype(bool)


def settings_dict(settings: ReconstructionSettings | SegmentationSettings) -> dict:
    """JSON-ready settings (`ReconstructionSettings.from_dict` reads them back)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(settings).items()}
