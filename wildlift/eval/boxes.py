"""Scoring automatic boxes (WildLIFT-A) against a simulated flight's true boxes.

The pieces the annotation benchmark and its slow test share:

- `synthetic_reconstruction_truth` / `reconstruction_truth`: what the emulated
  reconstruction did to the world, per frame (scale and ``recon_from_world``). The
  ``synthetic`` backend runs the emulator again with its own seed, so its reconstruction
  is not the one in the flight's ``cut3r/`` folder (whose truth is
  ``ground_truth/reconstruction.parquet``): a store built with it must be scored with
  `synthetic_reconstruction_truth`, which rebuilds that emulator (its scale and drift are
  drawn before any frame, so rebuilding it reproduces them exactly).
- `true_boxes_in_recon`: the true boxes of some animals at a frame, carried into that
  frame's reconstruction.
- `match_detections_to_truth`: which true animal each detection's mask shows (the one
  whose true visible mask it overlaps most).
- `raw_fits`: the lifted clusters of a video's tracked detections and their PCA boxes
  before any heading proposal (the same lift and fit as `wildlift.annotate.service.fit_video`).
- `heading_dots` / `flip_rate`: how a box's length axis points against the true front.

World, reconstruction and box frames follow `wildlift.annotate.fit`: a box's rotation maps
box-local (x length/front, y width/left, z height/up) to the frame it lives in.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from wildlift import reads
from wildlift.annotate.fit import ClusterFit, fit_clusters
from wildlift.annotate.service import DEPTH_MEDIAN, fit_input
from wildlift.errors import InputError
from wildlift.geometry import OrientedBoxes
from wildlift.io import rle as rle_io
from wildlift.rt.lift import LiftConfig
from wildlift.session import SessionLike, as_session
from wildlift.sim.emulate import (
    ReconstructionEmulator,
    ReconstructionSettings,
    ReconstructionTruth,
    scene_reconstruction,
)


def _gt(flight_dir: Path) -> Path:
    path = Path(flight_dir) / "ground_truth"
    if not path.is_dir():
        raise InputError(f"{flight_dir}: not a simulated flight (no ground_truth/)")
    return path


@lru_cache(maxsize=8)
def _cameras(gt: Path) -> tuple[np.ndarray, np.ndarray]:
    t = pq.read_table(gt / "cameras.parquet", columns=["cam2world", "K"]).to_pydict()
    return (np.array(t["cam2world"], dtype=float).reshape(-1, 4, 4),
            np.array(t["K"], dtype=float).reshape(-1, 3, 3))


@lru_cache(maxsize=8)
def _animals(gt: Path) -> dict[tuple[int, int], np.ndarray]:
    """(frame, track_id) -> [cx, cy, cz, l, w, h, qw, qx, qy, qz]."""
    names = ["frame", "track_id", "cx", "cy", "cz", "l", "w", "h", "qw", "qx", "qy", "qz"]
    t = pq.read_table(gt / "animals.parquet", columns=names).to_pydict()
    values = np.column_stack([t[n] for n in names[2:]])
    return {(f, k): values[i] for i, (f, k) in enumerate(zip(t["frame"], t["track_id"],
                                                               strict=True))}


@lru_cache(maxsize=8)
def _masks(gt: Path) -> dict[int, list[tuple[int, dict[str, Any]]]]:
    """frame -> [(track_id, rle)] of the true visible masks."""
    t = pq.read_table(gt / "masks.parquet",
                      columns=["frame", "track_id", "height", "width", "counts"]).to_pydict()
    out: dict[int, list[tuple[int, dict[str, Any]]]] = {}
    for f, k, h, w, c in zip(t["frame"], t["track_id"], t["height"], t["width"], t["counts"],
                             strict=True):
        out.setdefault(f, []).append((k, {"size": [h, w], "counts": c}))
    return out


def reconstruction_truth(flight_dir: Path) -> ReconstructionTruth:
    """The truth of the flight's own emulated reconstruction (its ``cut3r/`` folder, what
    the ``precomputed`` backend reads), from ``ground_truth/reconstruction.parquet``."""
    gt = _gt(flight_dir)
    t = pq.read_table(gt / "reconstruction.parquet").to_pydict()
    drawn = json.loads((Path(flight_dir) / "scene.json").read_text())["reconstruction"]
    field = None
    if t.get("field_rows") and t["field_rows"][0]:
        shape = (len(t["frame"]), t["field_rows"][0], t["field_cols"][0])
        field = np.array(t["depth_field"], dtype=float).reshape(shape)
    # Flights simulated before the presets kept the drawn focal error as focal_error.
    focal = drawn.get("drawn_focal_error", drawn.get("focal_error", 0.0))
    return ReconstructionTruth(np.array(t["scale"], dtype=float),
                               np.array(t["recon_from_world"], dtype=float).reshape(-1, 4, 4),
                               float(focal), field)


def synthetic_reconstruction_truth(flight_dir: Path, *, seed: int = 0,
                                   settings: ReconstructionSettings | None = None
                                   ) -> ReconstructionTruth:
    """The truth of what the ``synthetic`` reconstruction backend (seed, settings) gives
    for this flight: the same emulator on the same true cameras. ``settings`` default to
    the flight's own, as the backend's do."""
    gt = _gt(flight_dir)
    cam2world, K = _cameras(gt)
    scene = json.loads((Path(flight_dir) / "scene.json").read_text())
    emulator = ReconstructionEmulator(settings or scene_reconstruction(scene),
                                      np.random.default_rng(seed), cam2world=cam2world, K=K,
                                      width=scene["width"], height=scene["height"])
    return emulator.truth()


def store_reconstruction_truth(store: SessionLike, video_id: str, flight_dir: Path
                               ) -> tuple[ReconstructionTruth | None, str | None]:
    """What the video's reconstruction did to the world, if a simulator backend made it;
    None (with the reason) for a real model, whose frame no truth describes."""
    from wildlift.sim.emulate import ReconstructionSettings

    run = reads.latest_run(as_session(store), video_id, "reconstruct")
    if run is None:
        return None, "not reconstructed"
    backend, settings = run.backend, run.settings
    if backend == "synthetic":
        return synthetic_reconstruction_truth(
            flight_dir, seed=int(settings.get("seed", 0)),
            settings=ReconstructionSettings.from_dict(settings.get("settings", {}))), None
    if backend == "precomputed":
        return reconstruction_truth(flight_dir), None
    return None, f"the {backend} reconstruction has no known frame to carry the truth into"


def true_boxes_in_recon(flight_dir: Path, frame: int, track_ids: Sequence[int], *,
                        truth: ReconstructionTruth | None = None,
                        per_frame_scale: bool = True) -> OrientedBoxes:
    """The true boxes of ``track_ids`` (in that order) at ``frame``, in the frame's
    reconstruction. ``truth`` defaults to `reconstruction_truth` (the flight's own cut3r/);
    pass `synthetic_reconstruction_truth` for a store reconstructed by that backend.

    ``recon_from_world`` is a similarity M = [s Q | t] (Q a rotation, s its global scale),
    but the emulated depth of frame i is the true depth times ``scale[i]``, which drifts
    from s frame to frame; the reconstructed points of the frame therefore sit at
    C + (scale[i] / s) (M p - C) about the camera centre C = M eye. With
    ``per_frame_scale`` (default) the box is carried by that map: centre
    C + scale[i] Q (c - eye), dims scale[i] d, rotation Q R. Without it, by M alone
    (centre M c, dims s d): off by the drift, a share |scale[i] / s - 1| of the camera
    distance (about 1-3 % after 200 frames at the default drift, metres at 100 m).
    Neither map holds the emulated focal error (std 3 %), which squeezes the
    reconstruction sideways by 1 / (1 + error): no similarity can undo it.
    """
    gt = _gt(flight_dir)
    truth = truth if truth is not None else reconstruction_truth(flight_dir)
    animals = _animals(gt)
    try:
        rows = np.array([animals[(int(frame), int(k))] for k in track_ids]).reshape(-1, 10)
    except KeyError as missing:
        raise InputError(f"{flight_dir}: no true box for (frame, track) {missing}") from None
    M = truth.recon_from_world[frame]
    s = float(np.cbrt(np.linalg.det(M[:3, :3])))
    Q = M[:3, :3] / s
    boxes = OrientedBoxes(rows[:, 0:3], rows[:, 3:6], rows[:, 6:10])
    if per_frame_scale:
        eye = _cameras(gt)[0][frame, :3, 3]
        k = float(truth.scale[frame])
        center = (M[:3, :3] @ eye + M[:3, 3]) + k * (boxes.center - eye) @ Q.T
        dims = k * boxes.dims
    else:
        center = boxes.center @ M[:3, :3].T + M[:3, 3]
        dims = s * boxes.dims
    return OrientedBoxes.from_matrices(center, dims, Q @ boxes.rotation)


@lru_cache(maxsize=8)
def _parts(gt: Path) -> dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(frame, track_id) -> the body's ellipsoids: centres (P, 3), rotations (P, 3, 3),
    semi-axes (P, 3), world frame."""
    path = gt / "parts.parquet"
    if not path.is_file():
        raise InputError(f"{gt}: no parts.parquet (the flight was simulated before the "
                         "bodies were recorded; simulate it again)")
    t = pq.read_table(path).to_pydict()
    rows: dict[tuple[int, int], list[int]] = {}
    for i, key in enumerate(zip(t["frame"], t["track_id"], strict=True)):
        rows.setdefault(key, []).append(i)
    centers = np.column_stack([t["cx"], t["cy"], t["cz"]])
    rotations = np.array(t["rotation"], dtype=float).reshape(-1, 3, 3)
    semi = np.column_stack([t["a"], t["b"], t["c"]])
    return {k: (centers[i], rotations[i], semi[i]) for k, i in rows.items()}


def _unit_sphere(n: int) -> np.ndarray:
    """``n`` near-uniform points (n, 3) on the unit sphere (a Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k
    r = np.sqrt(1 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def body_surface(centers: np.ndarray, rotations: np.ndarray, semi_axes: np.ndarray,
                 axes: np.ndarray, *, n: int = 128) -> np.ndarray:
    """Points (P * (n + 2K), 3) on the surface of a union of ellipsoids (``centers (P, 3)``,
    ``rotations (P, 3, 3)``, ``semi_axes (P, 3)``): ``n`` lattice points per ellipsoid and
    its support points along +- each of ``axes (K, 3)``, so that the points' extent along
    those axes is the body's own."""
    sphere = _unit_sphere(n)
    lattice = np.einsum("pij,pkj->pki", rotations, sphere[None] * semi_axes[:, None, :])
    directions = np.concatenate([axes, -axes])  # (2K, 3)
    local = np.einsum("pji,kj->pki", rotations, directions) * semi_axes[:, None, :]  # diag(a) R^T u
    norm = np.linalg.norm(local, axis=-1, keepdims=True)
    support = np.einsum("pij,pkj->pki", rotations, local * semi_axes[:, None, :] / norm)
    return (np.concatenate([lattice, support], axis=1) + centers[:, None, :]).reshape(-1, 3)


def reconstruction_boxes(flight_dir: Path, frames: Sequence[int], track_ids: Sequence[int], *,
                         truth: ReconstructionTruth, model_size: int | None = None
                         ) -> OrientedBoxes:
    """The boxes a person would draw on the reconstruction (one per (frame, track_id)
    pair), for acceptance against the reconstruction (``docs/emulation.md``).

    The true body's surface, hidden side too, goes through the emulator's frame-wide
    distortion (`wildlift.sim.emulate.frame_wide_points`: the frame's similarity, per-frame
    scale, depth field and focal error). The box keeps the true box's up, carried into the
    reconstruction, and turns its front the way the distortion turns it at the body's
    centre (a person sees the sheared body); it then bounds the distorted points. Under
    the ``clean`` preset this is the true box in the reconstruction.
    """
    from wildlift.io.cut3r import Cut3rLayout
    from wildlift.sim.emulate import frame_wide_points

    gt = _gt(flight_dir)
    scene = json.loads((Path(flight_dir) / "scene.json").read_text())
    size = model_size or scene_reconstruction(scene).model_size
    layout = Cut3rLayout.for_frame(scene["width"], scene["height"], size)
    cam2world, K = _cameras(gt)
    animals, parts = _animals(gt), _parts(gt)
    centers, dims, rotations = [], [], []
    for frame, track_id in zip(frames, track_ids, strict=True):
        key = (int(frame), int(track_id))
        if key not in parts:
            raise InputError(f"{flight_dir}: no body for (frame, track) {key}")
        row = animals[key]
        true = OrientedBoxes(row[None, 0:3], row[None, 3:6], row[None, 6:10])
        R, c = true.rotation[0], true.center[0]
        surface = body_surface(*parts[key], R.T)
        step = 0.05 * float(np.max(row[3:6]))
        probe = np.array([c, c + step * R[:, 0]])
        mapped = frame_wide_points(np.concatenate([surface, probe]), key[0], truth,
                                   cam2world=cam2world[key[0]], K=K[key[0]], layout=layout)
        points, probe = mapped[:-2], mapped[-2:]
        M = truth.recon_from_world[key[0]][:3, :3]
        up = (M / np.cbrt(np.linalg.det(M))) @ R[:, 2]
        front = probe[1] - probe[0]
        front -= np.dot(front, up) * up
        front /= np.linalg.norm(front)
        axes = np.column_stack([front, np.cross(up, front), up])
        local = points @ axes
        low, high = local.min(axis=0), local.max(axis=0)
        centers.append(axes @ ((low + high) / 2))
        dims.append(high - low)
        rotations.append(axes)
    return OrientedBoxes.from_matrices(np.array(centers).reshape(-1, 3),
                                       np.array(dims).reshape(-1, 3),
                                       np.array(rotations).reshape(-1, 3, 3))


@dataclass(frozen=True)
class TruthMatch:
    """The true animal a detection shows: ``track_id`` (None when its mask touches no
    true visible mask), ``overlap`` pixels shared with it, ``det_pixels`` of the
    detection, and ``second`` the overlap with the next-best animal (> 0 hints at a
    merged detection)."""

    track_id: int | None
    overlap: int
    det_pixels: int
    second: int

    @property
    def purity(self) -> float:
        """Share of the detection's pixels on its animal."""
        return self.overlap / self.det_pixels if self.det_pixels else 0.0


def match_detections_to_truth(flight_dir: Path, detections: Iterable[Mapping[str, Any]]
                              ) -> list[TruthMatch]:
    """For each detection (a mapping with ``frame`` and ``rle``: a COCO RLE dict, or its
    counts string with ``size`` [H, W] given alongside), the true animal whose visible
    mask (``ground_truth/masks.parquet``) it overlaps most, in input order."""
    masks = _masks(_gt(flight_dir))
    decoded: dict[int, list[tuple[int, np.ndarray]]] = {}
    out = []
    for d in detections:
        frame = int(d["frame"])
        rle = d["rle"] if isinstance(d["rle"], Mapping) else {"size": d["size"],
                                                               "counts": d["rle"]}
        mask = rle_io.decode(rle)
        if frame not in decoded:
            decoded[frame] = [(k, rle_io.decode(r)) for k, r in masks.get(frame, [])]
        overlaps = sorted(((int(np.count_nonzero(mask & m)), k) for k, m in decoded[frame]),
                          reverse=True)
        best = overlaps[0] if overlaps else (0, None)
        out.append(TruthMatch(best[1] if best[0] > 0 else None, best[0],
                              int(np.count_nonzero(mask)),
                              overlaps[1][0] if len(overlaps) > 1 else 0))
    return out


RawFit = ClusterFit
"""One tracked detection's cluster and its PCA box before the heading proposal."""


def raw_fits(store: SessionLike, video_id: str, *, trim: float = 0.02,
             depth_median: int = DEPTH_MEDIAN) -> list[RawFit]:
    """Every tracked, not dropped detection of the video with at least 4 points, lifted
    and boxed by the fit's own core (`fit_clusters`, with `fit_video`'s inputs: the
    tracking run's lift settings, the gimbal's up when every frame has it), but with PCA's
    own heading signs; ``box`` is None where the fit refused the cluster. Pass the
    ``trim`` and ``depth_median`` the fit used."""
    given = fit_input(as_session(store), video_id)
    config = dataclasses.replace(LiftConfig(**given.track_run.settings["lift"]),
                                 depth_median=depth_median)
    return fit_clusters(given.frames, config, size=[given.record.height, given.record.width],
                        trim=trim)


def heading_dots(box_rotations: np.ndarray, true_rotations: np.ndarray) -> np.ndarray:
    """Cosine (N,) between each box's length axis and its true front (both (N, 3, 3),
    box-local to the same frame)."""
    a = np.asarray(box_rotations, dtype=float)[..., :, 0]
    b = np.asarray(true_rotations, dtype=float)[..., :, 0]
    return np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))


def yaw_error_deg(box_rotation: np.ndarray, true_rotation: np.ndarray) -> np.ndarray:
    """Angle (N,) in [0, 90] degrees between the box's length axis and the true one,
    both projected onto the plane normal to the true up (the true box's z axis); the
    sign of the axis is ignored. Rotations (N, 3, 3) box-local to one frame."""
    a = np.asarray(box_rotation, dtype=float)[..., :, 0]
    b = np.asarray(true_rotation, dtype=float)[..., :, 0]
    up = np.asarray(true_rotation, dtype=float)[..., :, 2]
    up = up / np.linalg.norm(up, axis=-1, keepdims=True)
    a = a - np.sum(a * up, axis=-1, keepdims=True) * up
    b = b - np.sum(b * up, axis=-1, keepdims=True) * up
    cos = np.abs(np.sum(a * b, axis=-1)) / np.maximum(
        np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-12)
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def flip_rate(box_rotations: np.ndarray, true_rotations: np.ndarray) -> float:
    """Share of boxes whose length axis points against the true front (cosine < 0).
    A box whose length lies along the true width counts by the sign of a small cosine:
    read it with the share of such swaps (|cosine| < cos 45 degrees) beside it."""
    dots = heading_dots(box_rotations, true_rotations)
    if dots.size == 0:
        raise InputError("flip_rate of no boxes")
    return float(np.mean(dots < 0))


@dataclass(frozen=True)
class BoxScores:
    """Per fitted box (the ``boxes`` view's automatic rows matched to a true animal):
    ``frame``, ``track_id`` (the tracker's), ``true_track_id``, ``iou`` 3D IoU with the
    true box, ``dot_raw`` / ``dot_fitted`` the cosine between the length axis and the true
    front before (PCA's signs) and after the heading proposal, ``yaw_deg`` the sign-free
    yaw error (`yaw_error_deg`), ``purity`` of the
    detection's mask, ``range_m`` the true distance from the camera to the animal's
    centre (metres). ``unmatched`` counts boxes whose mask touches no true animal.
    ``iou_recon`` and ``yaw_recon_deg`` score the same boxes against the reconstruction."""

    frame: np.ndarray
    track_id: np.ndarray
    true_track_id: np.ndarray
    iou: np.ndarray
    dot_raw: np.ndarray
    dot_fitted: np.ndarray
    yaw_deg: np.ndarray
    purity: np.ndarray
    range_m: np.ndarray
    unmatched: int
    iou_recon: np.ndarray | None = None
    """3D IoU with the box a person would draw on the reconstruction
    (`reconstruction_boxes`); None when the flight records no bodies."""
    yaw_recon_deg: np.ndarray | None = None
    """The yaw error against that box."""

    def __len__(self) -> int:
        return len(self.iou)


def matched_boxes(store: SessionLike, video_id: str, flight_dir: Path, *,
                  source: str | None = None) -> list[tuple[dict[str, Any], TruthMatch]]:
    """The video's rows of the ``boxes`` view that have a detection (only ``source``'s when
    given), by track and frame, each with the true animal its mask shows."""
    session = as_session(store)
    where = "" if source is None else " AND b.source = ?"
    boxes = session.rows("SELECT b.frame, b.track_id, b.det_track_id, b.cx, b.cy, b.cz, "
                  "b.l, b.w, b.h, "
                  "b.qw, b.qx, b.qy, b.qz, d.rle FROM boxes b JOIN detections d ON "
                  "d.video_id = b.video_id AND d.frame = b.frame AND d.track_id = b.det_track_id "
                  f"WHERE b.video_id = ?{where} ORDER BY b.track_id, b.frame",
                  [video_id] if source is None else [video_id, source])
    size = reads.video(session, video_id, need_file=False)
    matches = match_detections_to_truth(flight_dir, [
        {"frame": b["frame"], "rle": b["rle"], "size": [size.height, size.width]}
        for b in boxes])
    return list(zip(boxes, matches, strict=True))


def score_video(store_path: Path, video_id: str, flight_dir: Path, *,
                truth: ReconstructionTruth, trim: float = 0.02,
                depth_median: int = DEPTH_MEDIAN) -> BoxScores:
    """Score the automatic boxes of a video fitted by ``fit_video`` (with ``trim`` and
    ``depth_median``) against the flight's truth carried into the reconstruction
    ``truth`` describes."""
    from wildlift.geometry.iou import iou_3d

    boxes = matched_boxes(store_path, video_id, flight_dir, source="auto")
    raw = {(r.frame, r.track_id): r.box
           for r in raw_fits(store_path, video_id, trim=trim, depth_median=depth_median)}
    kept = [(b, m) for b, m in boxes if m.track_id is not None]
    if not kept:
        raise InputError(f"video {video_id!r}: no box matches a true animal")
    fitted = OrientedBoxes(np.array([[b["cx"], b["cy"], b["cz"]] for b, _ in kept]),
                           np.array([[b["l"], b["w"], b["h"]] for b, _ in kept]),
                           np.array([[b["qw"], b["qx"], b["qy"], b["qz"]] for b, _ in kept]))
    true = [true_boxes_in_recon(flight_dir, b["frame"], [m.track_id], truth=truth)
            for b, m in kept]
    true_boxes = OrientedBoxes(np.concatenate([t.center for t in true]),
                               np.concatenate([t.dims for t in true]),
                               np.concatenate([t.quat_wxyz for t in true]))
    raw_rot = []
    for b, _ in kept:
        # Raw fits are the tracker's; after a merge or split a box's track id is not.
        box = raw.get((b["frame"], b["det_track_id"]))
        if box is None:
            raise InputError(f"frame {b['frame']} track {b['track_id']}: no raw fit to compare")
        raw_rot.append(box.rotation)
    gt = _gt(flight_dir)
    eyes, animals = _cameras(gt)[0][:, :3, 3], _animals(gt)
    range_m = [float(np.linalg.norm(animals[(b["frame"], m.track_id)][:3] - eyes[b["frame"]]))
               for b, m in kept]
    iou_recon = yaw_recon = None
    if (gt / "parts.parquet").is_file():
        seen = reconstruction_boxes(flight_dir, [b["frame"] for b, _ in kept],
                                    [m.track_id for _, m in kept], truth=truth)
        iou_recon = iou_3d(fitted, seen)
        yaw_recon = yaw_error_deg(fitted.rotation, seen.rotation)
    return BoxScores(
        frame=np.array([b["frame"] for b, _ in kept]),
        track_id=np.array([b["det_track_id"] for b, _ in kept]),
        true_track_id=np.array([m.track_id for _, m in kept]),
        iou=iou_3d(fitted, true_boxes),
        dot_raw=heading_dots(np.array(raw_rot), true_boxes.rotation),
        dot_fitted=heading_dots(fitted.rotation, true_boxes.rotation),
        yaw_deg=yaw_error_deg(fitted.rotation, true_boxes.rotation),
        purity=np.array([m.purity for _, m in kept]),
        range_m=np.array(range_m),
        unmatched=len(boxes) - len(kept), iou_recon=iou_recon, yaw_recon_deg=yaw_recon)
