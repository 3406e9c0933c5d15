"""The emulators do what their settings say, measured on rendered frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from support.sim import render_frames

from wildlift.geometry import invert_pose, pixel_rays
from wildlift.io import rle
from wildlift.sim import build_scene
from wildlift.sim.emulate import (
    ReconstructionEmulator,
    ReconstructionSettings,
    SegmentationEmulator,
    SegmentationSettings,
    depth_edges,
    pointmap,
)
from wildlift.sim.render import ANIMAL_BASE, LABEL_GROUND

EXACT = ReconstructionSettings(depth_noise=0.0, scale_drift=0.0, rotation_drift_deg=0.0,
                               translation_drift=0.0, focal_error=0.0, flying_fraction=0.0)


def _emulator(rendered, settings, seed=0):
    flight = rendered.scene.flight
    return ReconstructionEmulator(settings, np.random.default_rng(seed),
                                  cam2world=flight.cam2world, K=flight.K, width=flight.width,
                                  height=flight.height)


@pytest.fixture(scope="module")
def model_size_frames():
    """Frames at CUT3R's own 512 x 288, where model pixels are video pixels."""
    return render_frames(build_scene("zebra-crossing", 0, size=(512, 288)), [0, 30, 60])


def test_an_exact_reconstruction_is_the_world_seen_from_the_first_camera(model_size_frames):
    rendered = model_size_frames
    rec = _emulator(rendered, ReconstructionSettings(**{**EXACT.__dict__, "scale": 0.25}))
    flight = rendered.scene.flight
    view0, _ = rec.frame(0, rendered.frames[0].depth)
    assert np.allclose(view0.cam2world, np.eye(4), atol=1e-9)
    for f, frame in rendered.frames.items():
        view, info = rec.frame(f, frame.depth)
        assert view.depth.shape == (288, 512) and view.K[0, 2] == 256 and view.K[1, 2] == 144
        ground = frame.labels == LABEL_GROUND
        points = pointmap(view)[ground]  # model size equals the video size here
        rays = pixel_rays(flight.K[f], flight.width, flight.height)[ground]
        world = (rays * frame.depth[ground][:, None]) @ flight.cam2world[f][:3, :3].T \
            + flight.cam2world[f][:3, 3]
        expected = (world - flight.cam2world[0][:3, 3]) @ flight.cam2world[0][:3, :3] * 0.25
        assert np.allclose(points, expected, atol=1e-4 * np.abs(expected).max())
        assert np.allclose(rec.truth().scale[f], 0.25)
        assert not info["flying"].any()


def test_depth_noise_grows_with_distance_as_set(mixed_frames):
    settings = ReconstructionSettings(scale=2.0, depth_noise=0.02, noise_reference_m=40.0,
                                      scale_drift=0.0, flying_fraction=0.0)
    rec = _emulator(mixed_frames, settings, seed=3)
    z_scores = []
    for f, frame in mixed_frames.frames.items():
        view, info = rec.frame(f, frame.depth)
        keep = ~info["edges"] & ~info["sky"]
        true = info["true_depth"][keep]
        error = view.depth[keep] / 2.0 - true
        z_scores.append(error / info["sigma"][keep])
        expected = 0.02 * true * true / 40.0
        assert np.allclose(info["sigma"][keep], expected)
    z = np.concatenate(z_scores)
    assert abs(z.mean()) < 0.1 and abs(z.std() - 1.0) < 0.1


def test_flying_pixels_sit_on_depth_edges_between_near_and_far(mixed_frames):
    rec = _emulator(mixed_frames, ReconstructionSettings(scale=1.0, depth_noise=0.0,
                                                         flying_fraction=0.5, scale_drift=0.0))
    edges_total, flying_total = 0, 0
    for f, frame in mixed_frames.frames.items():
        view, info = rec.frame(f, frame.depth)
        assert not np.any(info["flying"] & ~info["edges"])
        edges_total += info["edges"].sum()
        flying_total += info["flying"].sum()
        true = info["true_depth"].astype(np.float32)
        near = cv2.erode(np.where(info["sky"], 1e9, true).astype(np.float32), np.ones((3, 3)))
        far = cv2.dilate(np.where(info["sky"], 0, true).astype(np.float32), np.ones((3, 3)))
        fly = info["flying"]
        assert np.all(view.depth[fly] >= near[fly] * (1 - 1e-5))
        assert np.all(view.depth[fly] <= far[fly] * (1 + 1e-5))
    share = flying_total / edges_total
    assert abs(share - 0.5) < 4 * np.sqrt(0.25 / edges_total) + 0.01
    assert depth_edges(np.ones((5, 5)), 0.04).sum() == 0


def test_confidence_is_low_where_depth_is_unreliable(mixed_frames):
    rec = _emulator(mixed_frames, ReconstructionSettings())
    view, info = rec.frame(90, mixed_frames.frames[90].depth)
    assert view.conf.min() >= 1.0
    smooth = ~info["edges"] & ~info["sky"]
    assert np.median(view.conf[info["edges"]]) < 0.5 * np.median(view.conf[smooth])


def test_scale_and_pose_drift_slowly_from_the_first_frame(mixed_frames):
    settings = ReconstructionSettings(scale=1.0, scale_drift=0.002, rotation_drift_deg=0.05)
    rec = _emulator(mixed_frames, settings, seed=7)
    truth = rec.truth()
    steps = np.diff(np.log(truth.scale))
    assert truth.scale[0] == 1.0
    assert abs(steps.std() - 0.002) < 0.0004
    # The drifted world stays a similarity of the true one.
    for m in truth.recon_from_world[::50]:
        block = m[:3, :3]
        s = np.cbrt(np.linalg.det(block))
        assert np.allclose(block.T @ block, s * s * np.eye(3), atol=1e-9)
    first = invert_pose(mixed_frames.scene.flight.cam2world[0])
    assert np.allclose(truth.recon_from_world[0], first, atol=1e-12)


def test_the_global_scale_is_drawn_from_its_range():
    scales = []
    for seed in range(40):
        rec = ReconstructionEmulator(ReconstructionSettings(), np.random.default_rng(seed),
                                     cam2world=np.eye(4)[None], K=np.eye(3)[None], width=64,
                                     height=36)
        scales.append(rec.truth().scale[0])
    assert 0.2 <= min(scales) and max(scales) <= 5.0
    assert min(scales) < 0.6 and max(scales) > 2.0


# --- segmentation -----------------------------------------------------------------------


def _visible(rendered, f):
    rows = rendered.truth.animals
    return {t: v for fr, t, v in zip(rows["frame"], rows["track_id"], rows["visible_fraction"],
                                     strict=True) if fr == f}


def _classes(rendered):
    return {a.track_id: a.species for a in rendered.scene.animals}


def test_masks_erode_by_the_set_distance_without_jitter():
    mask = np.zeros((60, 80), dtype=bool)
    cv2.circle(mask.view(np.uint8), (40, 30), 15, 1, -1)
    emu = SegmentationEmulator(SegmentationSettings(boundary_jitter=0.0, erosion=2.0),
                               np.random.default_rng(0))
    out = emu.jitter(mask)
    inside = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    assert np.array_equal(out, inside > 2.0)
    assert out.sum() < mask.sum()


def test_jitter_moves_the_boundary_by_about_the_set_amount():
    mask = np.zeros((200, 200), dtype=bool)
    cv2.circle(mask.view(np.uint8), (100, 100), 60, 1, -1)
    emu = SegmentationEmulator(SegmentationSettings(boundary_jitter=1.5, erosion=0.0),
                               np.random.default_rng(1))
    changed = [np.sum(emu.jitter(mask) ^ mask) for _ in range(20)]
    perimeter = 2 * np.pi * 60
    # |displacement| of a N(0, 1.5) boundary is 1.2 px on average: about that many
    # pixels per unit of perimeter flip.
    per_length = np.mean(changed) / perimeter
    assert 0.7 < per_length < 1.7


def test_detections_drop_miss_and_merge_at_their_rates(mixed_frames, elephant_frames):
    settings = SegmentationSettings(dropout=0.25, false_positive_rate=0.0, merge_probability=0.0)
    emu = SegmentationEmulator(settings, np.random.default_rng(5))
    expected, detected = 0, 0
    for rendered in (mixed_frames, elephant_frames):
        for f, frame in rendered.frames.items():
            visible = _visible(rendered, f)
            for _ in range(20):
                dets = emu.frame(frame.labels, visible, _classes(rendered))
                eligible = [t for t, v in visible.items() if v >= settings.min_visible_fraction
                            and (frame.labels == ANIMAL_BASE + t).sum() >= settings.min_area]
                expected += len(eligible)
                detected += sum(1 for d in dets if d.track_ids[0] in eligible)
    rate = 1 - detected / expected
    assert abs(rate - 0.25) < 4 * np.sqrt(0.25 * 0.75 / expected)


def test_hidden_animals_are_missed_and_false_positives_arrive(mixed_frames):
    settings = SegmentationSettings(dropout=0.0, false_positive_rate=0.5, miss_when_hidden=1.0,
                                    min_visible_fraction=0.5)
    emu = SegmentationEmulator(settings, np.random.default_rng(9))
    fps, frames = 0, 0
    for f, frame in mixed_frames.frames.items():
        visible = _visible(mixed_frames, f)
        for _ in range(40):
            dets = emu.frame(frame.labels, visible, _classes(mixed_frames))
            frames += 1
            fps += sum(d.kind == "false_positive" for d in dets)
            for d in dets:
                if d.kind == "true":
                    assert visible[d.track_ids[0]] >= 0.5
                mask = rle.decode(d.detection.rle)
                assert mask.any() and d.detection.bbox == rle.bbox_xyxy(d.detection.rle)
                assert 0.0 <= d.detection.score <= 1.0
    assert abs(fps / frames - 0.5) < 4 * np.sqrt(0.5 / frames)


def test_heavily_overlapping_animals_come_back_as_one_mask(elephant_frames):
    settings = SegmentationSettings(merge_probability=1.0, merge_iou=0.05, dropout=0.0,
                                    false_positive_rate=0.0, min_visible_fraction=0.0)
    emu = SegmentationEmulator(settings, np.random.default_rng(2))
    merged = []
    for f, frame in elephant_frames.frames.items():
        for d in emu.frame(frame.labels, _visible(elephant_frames, f), _classes(elephant_frames)):
            if d.kind == "merged":
                merged.append((f, d))
    assert merged, "the elephant column overlaps in the image"
    f, d = merged[0]
    union = np.isin(elephant_frames.frames[f].labels, [ANIMAL_BASE + t for t in d.track_ids])
    mask = rle.decode(d.detection.rle)
    iou = (mask & union).sum() / (mask | union).sum()
    assert len(d.track_ids) == 2 and iou > 0.6


def test_the_prompt_decides_which_species_are_found(mixed_frames):
    emu = SegmentationEmulator(SegmentationSettings(prompt=("zebra",), dropout=0.0,
                                                    false_positive_rate=0.0),
                               np.random.default_rng(0))
    frame = mixed_frames.frames[0]
    dets = emu.frame(frame.labels, _visible(mixed_frames, 0), _classes(mixed_frames))
    assert dets and {d.detection.class_name for d in dets} == {"zebra"}


@pytest.mark.parametrize("seed", [0, 1])
def test_emulators_are_seeded(mixed_frames, seed):
    frame = mixed_frames.frames[40]
    outs = []
    for _ in range(2):
        emu = SegmentationEmulator(SegmentationSettings(false_positive_rate=1.0),
                                   np.random.default_rng(seed))
        dets = emu.frame(frame.labels, _visible(mixed_frames, 40), _classes(mixed_frames))
        outs.append([(d.kind, d.detection.rle["counts"], d.detection.score) for d in dets])
    assert outs[0] == outs[1]
