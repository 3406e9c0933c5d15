"""Emulators that degrade exact ground truth the way the real models do.

`ReconstructionEmulator` imitates CUT3R on aerial video: a world anchored at the first
camera with an unknown global scale, depth error that grows with distance, slow drift of
scale and pose over the sequence, a few per-cent error in the estimated focal length,
"flying pixels" that hang between foreground and background at depth edges, and a
confidence map that is low where those errors are large.

`SegmentationEmulator` imitates Grounded-SAM-2: masks whose boundaries wander by a pixel
or two and hug the body (thin legs vanish), animals missed when mostly hidden or too
small, random dropouts, occasional false positives on bushes and trees, and one merged
mask when two animals overlap heavily (the small-herd failure), each with SAM's
predicted-IoU score.

Both are seeded; their settings are frozen dataclasses whose defaults are named here.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from wildlift.geometry import axis_angle_to_matrix, invert_pose, pixel_rays
from wildlift.io import rle
from wildlift.io.cut3r import Cut3rFrame, Cut3rLayout
from wildlift.io.gsam2 import Detection
from wildlift.sim.render import ANIMAL_BASE, VEGETATION_BASE


@dataclass(frozen=True)
class ReconstructionSettings:
    """How the emulated reconstruction departs from the truth.

    Depth noise has standard deviation ``depth_noise * d * (d / noise_reference_m)`` at
    true depth d (relative error ``depth_noise`` at the reference distance, growing
    linearly with distance), a ``noise_smoothness`` share of it spatially smooth (a
    network's errors are correlated, not white). Scale and pose drift are random walks
    per frame; the global scale is drawn log-uniformly from ``scale_range`` unless
    ``scale`` is given.
    """

    model_size: int = 512
    scale: float | None = None
    scale_range: tuple[float, float] = (0.2, 5.0)
    depth_noise: float = 0.01
    noise_reference_m: float = 50.0
    noise_smoothness: float = 0.6
    scale_drift: float = 0.0015  # std of the log-scale step per frame
    rotation_drift_deg: float = 0.02  # std of the rotation step per frame, degrees
    translation_drift: float = 0.0005  # std of the step per frame, share of the mean range
    focal_error: float = 0.03  # std of the relative focal error of the sequence
    edge_threshold: float = 0.04  # relative depth jump between neighbours that is an edge
    flying_fraction: float = 0.6  # share of edge pixels that become flying pixels
    sky_depth_factor: float = 3.0  # sky depth, in units of the farthest ground depth
    max_confidence: float = 30.0


@dataclass(frozen=True)
class ReconstructionTruth:
    """What the emulator did, per frame (F,): the true ``scale (F,)`` (reconstruction units
    per metre of depth), ``recon_from_world (F, 4, 4)`` (the similarity taking world points
    to that frame's reconstruction), the relative ``focal_error`` of the sequence."""

    scale: np.ndarray
    recon_from_world: np.ndarray
    focal_error: float


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma: float) -> np.ndarray:
    """Unit-variance spatially correlated noise."""
    white = rng.standard_normal(shape).astype(np.float32)
    smooth = cv2.GaussianBlur(white, (0, 0), sigma)
    return smooth / max(float(smooth.std()), 1e-6)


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

    def truth(self) -> ReconstructionTruth:
        return ReconstructionTruth(self.depth_scale.copy(), self.recon_from_world.copy(),
                                   self.focal_error)

    def model_depth(self, depth_original: np.ndarray) -> np.ndarray:
        """True depth (H', W') at model pixels: the original pixel nearest each model pixel's
        centre (no blending, so edges stay sharp until the emulator blurs them)."""
        w, h = self.layout.model
        return depth_original.ravel()[self._sources].reshape(h, w)

    def frame(self, index: int, depth_original: np.ndarray) -> tuple[Cut3rFrame, dict]:
        """The emulated view of frame ``index`` from its true depth (H, W) (inf = sky).

        Returns the view and what was done to it (edge and flying-pixel masks, the noise
        standard deviation per pixel) for tests and evaluation.
        """
        s = self.settings
        rng = self.rng
        true_depth = self.model_depth(depth_original).astype(np.float64)
        sky = ~np.isfinite(true_depth)
        ground_max = float(true_depth[~sky].max()) if np.any(~sky) else 100.0
        filled = np.where(sky, ground_max * s.sky_depth_factor, true_depth)
        sigma = s.depth_noise * filled * (filled / s.noise_reference_m)
        smooth = _smooth_noise(rng, filled.shape, 6.0)
        white = rng.standard_normal(filled.shape)
        mix = s.noise_smoothness
        noise = np.sqrt(mix) * smooth + np.sqrt(1 - mix) * white
        depth = filled + sigma * noise
        edges = depth_edges(filled, s.edge_threshold) & ~sky
        flying = edges & (rng.random(filled.shape) < s.flying_fraction)
        if np.any(flying):
            near = cv2.erode(filled.astype(np.float32), np.ones((3, 3), np.uint8))
            far = cv2.dilate(filled.astype(np.float32), np.ones((3, 3), np.uint8))
            alpha = rng.uniform(0.2, 0.8, filled.shape)
            depth = np.where(flying, near + alpha * (far - near), depth)
        depth = np.maximum(depth, 1e-3 * filled) * self.depth_scale[index]

        falloff = 1.0 / (1.0 + (filled / (2 * s.noise_reference_m)) ** 2)
        conf = 1.0 + (s.max_confidence - 1.0) * falloff * rng.uniform(0.85, 1.0, filled.shape)
        conf = np.where(edges, 1.0 + 0.15 * (conf - 1.0), conf)
        conf = np.where(sky, 1.0 + 0.05 * rng.random(filled.shape), conf)

        K = self.K_model_true[index].copy()
        K[0, 0] *= 1 + self.focal_error
        K[1, 1] *= 1 + self.focal_error
        w, h = self.layout.model
        K[0, 2], K[1, 2] = w // 2, h // 2  # CUT3R puts the principal point at the centre
        cam2world = self.recon_from_world[index] @ self.cam2world[index]
        # Undo the similarity's scale on the rotation block: a pose stays rigid.
        scale = np.cbrt(np.linalg.det(cam2world[:3, :3]))
        cam2world[:3, :3] /= scale
        view = Cut3rFrame(cam2world=cam2world, K=K, depth=depth.astype(np.float32),
                          conf=conf.astype(np.float32))
        return view, {"edges": edges, "flying": flying, "sigma": sigma, "sky": sky,
                      "true_depth": true_depth}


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
    """JSON-ready settings."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(settings).items()}
