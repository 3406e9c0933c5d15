"""The emulators do what their settings say, measured on rendered frames."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.special import ndtri
from support.sim import render_frames

from wildlift.errors import InputError
from wildlift.geometry import invert_pose, pixel_rays
from wildlift.io import rle
from wildlift.sim import build_scene
from wildlift.sim.emulate import (
    PRESETS,
    ReconstructionEmulator,
    ReconstructionSettings,
    SegmentationEmulator,
    SegmentationSettings,
    depth_edges,
    frame_wide_points,
    pointmap,
    reconstruction_preset,
    settings_dict,
)
from wildlift.sim.render import ANIMAL_BASE, LABEL_GROUND

EXACT = PRESETS["clean"]
HARSH = PRESETS["harsh"]
GOLDEN = Path(__file__).parents[2] / "data" / "harsh_emulator.npz"


def _emulator(rendered, settings, seed=0):
    flight = rendered.scene.flight
    return ReconstructionEmulator(settings, np.random.default_rng(seed),
                                  cam2world=flight.cam2world, K=flight.K, width=flight.width,
                                  height=flight.height)


@pytest.fixture(scope="module")
def model_size_frames():
    """Frames at CUT3R's own 512 x 288, where model pixels are video pixels."""
    return render_frames(build_scene("zebra-crossing", 0, size=(512, 288)), [0, 30, 60])


def _golden_inputs():
    n = 4
    cam2world = np.tile(np.eye(4), (n, 1, 1))
    cam2world[:, 0, 3] = 0.5 * np.arange(n)
    K = np.tile(np.array([[40.0, 0, 24], [0, 40.0, 16], [0, 0, 1]]), (n, 1, 1))
    depth = np.full((32, 48), 60.0)
    depth[:, 20:] = 75.0
    depth[8:20, 8:16] = 52.0
    depth[:4] = np.inf
    return cam2world, K, depth


def test_the_harsh_preset_reproduces_the_first_emulator_exactly():
    """tests/data/harsh_emulator.npz was written by the emulator before the presets, with
    its defaults (model size 64): every figure made with it stays reproducible."""
    cam2world, K, depth = _golden_inputs()
    golden = np.load(GOLDEN)
    rec = ReconstructionEmulator(dataclasses.replace(HARSH, model_size=64),
                                 np.random.default_rng(5), cam2world=cam2world, K=K, width=48,
                                 height=32)
    for i in range(4):
        view, _ = rec.frame(i, depth * (1 + 0.01 * i))
        for name, value in (("depth", view.depth), ("conf", view.conf),
                            ("cam2world", view.cam2world), ("K", view.K)):
            np.testing.assert_allclose(value, golden[f"{name}{i}"], rtol=1e-6, atol=1e-9)
    truth = rec.truth()
    np.testing.assert_allclose(truth.scale, golden["scale"], rtol=1e-12)
    np.testing.assert_allclose(truth.recon_from_world, golden["recon_from_world"], atol=1e-12)
    assert truth.focal_error == pytest.approx(float(golden["focal_error"]))
    assert truth.depth_field is None


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_is_deterministic_per_seed(model_size_frames, preset):
    frame = model_size_frames.frames[30].depth
    a, _ = _emulator(model_size_frames, PRESETS[preset], seed=4).frame(30, frame)
    b, _ = _emulator(model_size_frames, PRESETS[preset], seed=4).frame(30, frame)
    c, _ = _emulator(model_size_frames, PRESETS[preset], seed=5).frame(30, frame)
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.conf, b.conf)
    assert np.array_equal(a.cam2world, b.cam2world)
    assert not np.array_equal(a.depth, c.depth)


def test_presets_are_named_and_recorded():
    assert set(PRESETS) == {"realistic", "harsh", "clean"}
    assert ReconstructionSettings() == PRESETS["realistic"]
    for name, settings in PRESETS.items():
        assert settings.preset == name
        assert ReconstructionSettings.from_dict(settings_dict(settings)) == settings
    # Settings recorded before the presets existed are the harsh ones.
    old = {k: v for k, v in settings_dict(HARSH).items() if k in (
        "model_size", "scale", "scale_range", "depth_noise", "noise_reference_m",
        "noise_smoothness", "scale_drift", "rotation_drift_deg", "translation_drift",
        "focal_error", "edge_threshold", "flying_fraction", "sky_depth_factor",
        "max_confidence")}
    assert ReconstructionSettings.from_dict(old) == HARSH
    with pytest.raises(InputError, match="unknown reconstruction preset 'soft'"):
        reconstruction_preset("soft")
    with pytest.raises(InputError, match="confidence must be one of"):
        ReconstructionSettings(confidence="guess")


def test_an_exact_reconstruction_is_the_world_seen_from_the_first_camera(model_size_frames):
    rendered = model_size_frames
    rec = _emulator(rendered, dataclasses.replace(EXACT, scale=0.25))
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
        assert not info["flying"].any() and not info["band"].any()
        assert np.all(view.conf[~info["sky"]] == EXACT.max_confidence)


def test_frame_wide_points_are_where_the_view_puts_the_surface(model_size_frames):
    """With the local noise off, the view's own points and `frame_wide_points` of the true
    surface agree: the map the reconstruction acceptance uses is the emulator's."""
    rendered = model_size_frames
    settings = dataclasses.replace(PRESETS["realistic"], white_noise=0.0, patch_noise=0.0,
                                   edge_blur_px=0.0)
    rec = _emulator(rendered, settings, seed=2)
    flight = rendered.scene.flight
    f = 60
    view, _ = rec.frame(f, rendered.frames[f].depth)
    ground = rendered.frames[f].labels == LABEL_GROUND
    rays = pixel_rays(flight.K[f], flight.width, flight.height)[ground]
    world = (rays * rendered.frames[f].depth[ground][:, None]) @ flight.cam2world[f][:3, :3].T \
        + flight.cam2world[f][:3, 3]
    mapped = frame_wide_points(world, f, rec.truth(), cam2world=flight.cam2world[f],
                               K=flight.K[f], layout=rec.layout)
    points = pointmap(view)[ground]
    assert np.allclose(mapped, points, atol=2e-4 * np.abs(points).max())


def _relative_error(rec, rendered, f):
    view, info = rec.frame(f, rendered.frames[f].depth)
    scale = rec.truth().scale[f]
    return view, info, view.depth / (scale * info["true_depth"]) - 1


def _correlation_length(fields: list[np.ndarray], lags: np.ndarray) -> float:
    """The lag (px) at which the horizontal autocorrelation of fields, pooled, falls to
    1/e, interpolated between ``lags``."""
    units = [(f - f.mean()) / f.std() for f in fields]
    corr = np.array([np.mean([np.mean(u[:, :-k] * u[:, k:]) for u in units]) for k in lags])
    below = int(np.argmax(corr < np.exp(-1)))
    k0, k1, c0, c1 = lags[below - 1], lags[below], corr[below - 1], corr[below]
    return float(k0 + (c0 - np.exp(-1)) / (c0 - c1) * (k1 - k0))


def test_realistic_local_noise_is_a_share_of_depth_with_its_correlation(mixed_frames):
    settings = dataclasses.replace(PRESETS["realistic"], field_sigma_log=0.0,
                                   edge_blur_px=0.0)
    rec = _emulator(mixed_frames, settings, seed=3)
    near_far, patches = [[], []], []
    for f in mixed_frames.frames:
        view, info, relative = _relative_error(rec, mixed_frames, f)
        white, patch = info["white"], info["patch"]
        assert np.allclose(relative[~info["sky"]], (white + patch)[~info["sky"]], atol=1e-5)
        assert abs(white.std() - settings.white_noise) < 0.05 * settings.white_noise
        assert abs(patch.std() - settings.patch_noise) < 0.1 * settings.patch_noise
        # White: uncorrelated from one pixel to the next.
        lag1 = np.mean(white[:, :-1] * white[:, 1:]) / white.var()
        assert abs(lag1) < 0.02
        patches.append(patch)
        keep = ~info["sky"]
        true = info["true_depth"]
        split = np.median(true[keep])
        near_far[0].append(relative[keep & (true < split)])
        near_far[1].append(relative[keep & (true >= split)])
    # Patch-scale: 1/e at ~16 px (five frames pooled; one frame varies by ~20 %).
    length = _correlation_length(patches, np.arange(1, 40))
    assert abs(length - settings.patch_correlation_px) < 0.1 * settings.patch_correlation_px
    near, far = (np.concatenate(x) for x in near_far)
    # A share of d: the relative error is the same near and far (not growing with d).
    assert abs(near.std() / far.std() - 1) < 0.1


def test_the_frame_wide_field_has_its_sigma_correlation_and_memory():
    cameras = np.tile(np.eye(4), (300, 1, 1))
    K = np.tile(np.array([[450.0, 0, 255.5], [0, 450.0, 143.5], [0, 0, 1]]), (300, 1, 1))
    independent = dataclasses.replace(PRESETS["realistic"], field_rho=0.0)
    rec = ReconstructionEmulator(independent, np.random.default_rng(1), cam2world=cameras, K=K,
                                 width=512, height=288)
    truth = rec.truth()
    w, h = rec.layout.model
    grid = np.stack(np.meshgrid(np.arange(0, w, 4), np.arange(0, h, 4)), -1).reshape(-1, 2)
    fields = np.array([truth.field_at(f, grid).reshape(len(range(0, h, 4)), -1)
                       for f in range(300)])
    assert abs(fields.std() - 0.05) < 0.005
    lags = np.arange(1, 100)  # in steps of 4 px
    corr = []
    for k in lags:
        a, b = fields[:, :, :-k], fields[:, :, k:]
        corr.append(np.mean(a * b) / np.sqrt(np.mean(a * a) * np.mean(b * b)))
    length = 4 * lags[int(np.argmax(np.array(corr) < np.exp(-1)))]
    assert abs(length - 256) < 0.1 * 256
    # AR(1) in time: neighbouring frames correlate at rho.
    rec = ReconstructionEmulator(PRESETS["realistic"], np.random.default_rng(2),
                                 cam2world=cameras, K=K, width=512, height=288)
    nodes = rec.truth().depth_field
    lag1 = np.mean(nodes[1:] * nodes[:-1]) / np.mean(nodes ** 2)
    assert abs(lag1 - 0.95) < 0.02


def _step_frame(settings, seed=0):
    """A flat scene whose left half is 50 m away and right half 80 m: one vertical depth
    discontinuity between columns 255 and 256 of a 512 x 288 model image."""
    depth = np.full((288, 512), 80.0)
    depth[:, :256] = 50.0
    K = np.array([[450.0, 0, 255.5], [0, 450.0, 143.5], [0, 0, 1]])
    rec = ReconstructionEmulator(settings, np.random.default_rng(seed),
                                 cam2world=np.eye(4)[None], K=K[None], width=512, height=288)
    view, info = rec.frame(0, depth)
    return view, info, rec.truth().scale[0]


def test_depth_edges_are_a_ramp_over_the_whole_band_with_low_confidence():
    settings = dataclasses.replace(PRESETS["realistic"], white_noise=0.0, patch_noise=0.0,
                                   field_sigma_log=0.0)
    view, info, scale = _step_frame(settings)
    depth = view.depth / scale
    band_cols = np.flatnonzero(info["band"][144])
    assert list(band_cols) == list(range(253, 259))  # 3 px either side: 2 sigma of 1.25 px
    assert np.all(info["band"][:, 253:259]) and not info["band"][:, :253].any()
    # Every band pixel lies between near and far, rising monotonically across the edge.
    ramp = depth[:, 253:259]
    assert np.all((ramp > 50.0) & (ramp < 80.0))
    assert np.all(np.diff(ramp, axis=1) > 0)
    # The ramp is the step blurred with the preset's sigma: invert the normal CDF.
    share = (depth[:, 256] - 50.0) / 30.0
    sigma = 0.5 / ndtri(share)
    assert abs(float(np.median(sigma)) - settings.edge_blur_px) < 0.1
    conf = view.conf[info["band"]]
    assert conf.min() >= 1.0 and conf.max() < 1.5
    assert np.all(view.conf[:, :250] == settings.max_confidence)  # no error, no doubt


def test_confidence_follows_the_error_actually_drawn(mixed_frames):
    settings = PRESETS["realistic"]
    rec = _emulator(mixed_frames, settings, seed=6)
    f = 90
    view, info, _ = _relative_error(rec, mixed_frames, f)
    truth = rec.truth()
    keep = ~info["sky"] & ~info["band"] & (view.conf > 1.0) & (view.conf < settings.max_confidence)
    expected = info["true_depth"] * truth.scale[f]
    w, h = rec.layout.model
    ray = np.linalg.norm(pixel_rays(rec.K_model_true[f], w, h), axis=-1)
    error = np.abs(view.depth - expected) * ray
    mean = expected[~info["sky"]].mean()
    spread = np.log(view.conf * error / (settings.confidence_alpha * mean))[keep]
    assert abs(np.median(spread)) < 0.05
    assert abs(spread.std() - settings.confidence_spread) < 0.05
    assert view.conf.min() >= 1.0 and view.conf.max() <= settings.max_confidence


def test_harsh_depth_noise_grows_with_distance_as_set(mixed_frames):
    settings = dataclasses.replace(HARSH, scale=2.0, depth_noise=0.02, noise_reference_m=40.0,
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


def test_harsh_flying_pixels_sit_on_depth_edges_between_near_and_far(mixed_frames):
    rec = _emulator(mixed_frames, dataclasses.replace(HARSH, scale=1.0, depth_noise=0.0,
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


def test_harsh_confidence_is_low_where_depth_is_unreliable(mixed_frames):
    rec = _emulator(mixed_frames, HARSH)
    view, info = rec.frame(90, mixed_frames.frames[90].depth)
    assert view.conf.min() >= 1.0
    smooth = ~info["edges"] & ~info["sky"]
    assert np.median(view.conf[info["edges"]]) < 0.5 * np.median(view.conf[smooth])


def test_scale_and_pose_drift_slowly_from_the_first_frame(mixed_frames):
    settings = dataclasses.replace(HARSH, scale=1.0, scale_drift=0.002, rotation_drift_deg=0.05)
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


def test_realistic_scale_jitters_per_frame_on_top_of_the_walk(mixed_frames):
    settings = dataclasses.replace(PRESETS["realistic"], scale=1.0, scale_drift=0.0)
    truth = _emulator(mixed_frames, settings, seed=8).truth()
    log_scale = np.log(truth.scale)
    assert log_scale[0] == 0.0
    assert abs(log_scale[1:].std() - settings.scale_jitter) < 0.2 * settings.scale_jitter


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_the_global_scale_is_drawn_from_its_range(preset):
    settings = PRESETS[preset]
    lo, hi = settings.scale_range
    scales = []
    for seed in range(40):
        rec = ReconstructionEmulator(settings, np.random.default_rng(seed),
                                     cam2world=np.eye(4)[None], K=np.eye(3)[None], width=64,
                                     height=36)
        scales.append(rec.truth().scale[0])
    assert lo <= min(scales) and max(scales) <= hi
    assert min(scales) < lo * (hi / lo) ** 0.25 and max(scales) > hi / (hi / lo) ** 0.25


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
