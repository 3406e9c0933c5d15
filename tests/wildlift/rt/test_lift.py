"""Mask lifting: the right pixels, the IQR filter, dropped clusters, and the simulator."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from support.sim import render_frames

from wildlift.errors import InputError
from wildlift.geometry import axis_angle_to_matrix
from wildlift.io import rle
from wildlift.io.cut3r import Cut3rLayout
from wildlift.rt.lift import LiftConfig, ground_heights, lift, mask_crop, masked_median
from wildlift.rt.types import Reconstruction
from wildlift.sim import build_scene
from wildlift.sim.emulate import PRESETS, ReconstructionEmulator
from wildlift.sim.render import ANIMAL_BASE
from wildlift.sim.truth import scene_boxes

NO_FILTER = LiftConfig(iqr_factor=1e9)


def _recon(layout: Cut3rLayout, depth: np.ndarray, conf: np.ndarray | None = None,
           cam2world: np.ndarray | None = None) -> Reconstruction:
    w, h = layout.model
    K = np.array([[400.0, 0, w / 2], [0, 400.0, h / 2], [0, 0, 1]])
    conf = np.full(depth.shape, 10.0) if conf is None else conf
    return Reconstruction(0, depth, conf, np.eye(4) if cam2world is None else cam2world, K,
                          layout)


def _blobs(rng: np.random.Generator, width: int, height: int, n: int) -> list[np.ndarray]:
    """n random elliptic masks (H, W) at the video's resolution, one of them on the border."""
    yy, xx = np.mgrid[:height, :width]
    masks = []
    for k in range(n):
        cx, cy = (0.0, height / 2) if k == 0 else (rng.uniform(0, width), rng.uniform(0, height))
        ax, ay = rng.uniform(0.03, 0.15) * width, rng.uniform(0.03, 0.15) * height
        masks.append(((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2 < 1)
    return masks


@pytest.mark.parametrize("video", [(1280, 720), (240, 136)])
def test_a_cluster_is_the_points_whose_model_pixels_map_into_the_mask(video):
    layout = Cut3rLayout.for_frame(*video)
    w, h = layout.model
    rng = np.random.default_rng(1)
    depth = rng.uniform(20, 40, (h, w))
    conf = rng.uniform(1, 3, (h, w))
    pose = np.eye(4)
    pose[:3, :3] = axis_angle_to_matrix(np.array([0.3, -0.5, 0.8]) / np.sqrt(0.98), 0.4)
    pose[:3, 3] = [5.0, -2.0, 7.0]
    recon = _recon(layout, depth, conf, pose)
    masks = _blobs(rng, *video, 6)
    config = LiftConfig(iqr_factor=1e9, min_confidence=1.5)
    clusters = lift(recon, masks, config)

    points_world = recon.points_world().reshape(-1, 3)
    usable = conf.ravel() >= 1.5
    for k, (mask, cluster) in enumerate(zip(masks, clusters, strict=True)):
        under = mask.ravel()[layout.source_pixels()] & usable  # every model pixel, one by one
        assert cluster.det_index == k and cluster.dropped is None
        assert cluster.n_raw == cluster.n_points == under.sum() > 0
        assert cluster.points_world.dtype == np.float32
        np.testing.assert_allclose(cluster.points_world, points_world[under], rtol=1e-6)
        np.testing.assert_allclose(cluster.centroid, points_world[under].mean(axis=0),
                                   rtol=1e-12)
        np.testing.assert_allclose(cluster.extent, np.ptp(points_world[under], axis=0),
                                   rtol=1e-6)


def test_the_iqr_filter_removes_flying_pixels_and_keeps_the_animal():
    layout = Cut3rLayout.for_frame(1280, 720)
    w, h = layout.model
    depth = np.full((h, w), 70.0)  # ground behind
    depth[100:140, 200:280] = 50.0  # the animal, 80 x 40 model pixels
    video_mask = np.zeros((720, 1280), bool)
    video_mask[250:350, 500:700] = True  # exactly those model pixels (2.5 video px each)
    flying = np.zeros((h, w), bool)
    flying[100, 200:280:3] = flying[139, 201:280:4] = True  # along the silhouette
    depth[flying] = 60.0  # hanging halfway between the animal and the ground
    recon = _recon(layout, depth)
    cluster = lift(recon, [video_mask])[0]

    inliers = recon.points_world()[100:140, 200:280][~flying[100:140, 200:280]]
    assert cluster.dropped is None
    assert cluster.n_raw == 80 * 40 and cluster.n_points == len(inliers)
    np.testing.assert_allclose(cluster.points_world, inliers, rtol=1e-6)
    np.testing.assert_allclose(cluster.centroid, inliers.mean(axis=0), rtol=1e-12)
    assert cluster.extent[2] == pytest.approx(0.0, abs=1e-9)  # a flat animal again
    # Without the filter the flying pixels stay and drag the centroid back.
    raw = lift(recon, [video_mask], NO_FILTER)[0]
    assert raw.n_points == 80 * 40 and raw.centroid[2] > cluster.centroid[2] + 0.05


def test_masked_median_ignores_what_lies_outside_the_mask():
    rng = np.random.default_rng(3)
    depth = rng.uniform(1, 9, (7, 9))
    inside = rng.random((7, 9)) < 0.6
    got = masked_median(depth, inside, 3)
    for y, x in zip(*np.nonzero(inside), strict=True):
        window = (slice(max(y - 1, 0), y + 2), slice(max(x - 1, 0), x + 2))
        assert got[y, x] == np.median(depth[window][inside[window]])


def test_the_depth_median_takes_noise_off_the_viewing_ray_and_keeps_the_relief():
    layout = Cut3rLayout.for_frame(1280, 720)
    w, h = layout.model
    rng = np.random.default_rng(0)
    truth = np.full((h, w), 70.0)
    truth[100:140, 200:280] = 50.0 + np.linspace(0.0, 2.0, 80)[None, :]  # a sloping back
    noisy = truth + rng.normal(0.0, 0.5, truth.shape)
    video_mask = np.zeros((720, 1280), bool)
    video_mask[250:350, 500:700] = True
    exact = lift(_recon(layout, truth), [video_mask], NO_FILTER)[0].points_world
    raw = lift(_recon(layout, noisy), [video_mask], NO_FILTER)[0].points_world
    smooth = lift(_recon(layout, noisy), [video_mask],
                  LiftConfig(iqr_factor=1e9, depth_median=5))[0].points_world
    # Points stay on their rays (the camera sits at the origin looking along +z) ...
    rays = lambda p: p[:, :2] / p[:, 2:]  # noqa: E731
    np.testing.assert_allclose(rays(smooth), rays(exact), rtol=1e-5, atol=1e-9)
    # ... and come back near the true surface, relief kept.
    assert np.std(smooth[:, 2] - exact[:, 2]) < 0.35 * np.std(raw[:, 2] - exact[:, 2])
    assert np.ptp(smooth[:, 2]) == pytest.approx(np.ptp(exact[:, 2]), abs=0.6)
    with pytest.raises(InputError, match="odd"):
        LiftConfig(depth_median=4)


def test_the_ground_around_a_mask_skips_its_smeared_edge_and_the_other_animals():
    # The camera sits at the origin looking along +z, so up is -z: flat ground at depth
    # 70 is at height -70, an animal at depth 50 twenty units above it.
    layout = Cut3rLayout.for_frame(512, 288)  # model pixels are video pixels
    depth = np.full((288, 512), 70.0)
    animal, neighbour = np.zeros((288, 512), bool), np.zeros((288, 512), bool)
    animal[100:140, 200:260] = True
    neighbour[100:140, 262:300] = True  # right beside it, taller
    depth[animal], depth[neighbour] = 50.0, 40.0
    smear = np.zeros_like(animal)
    smear[98:142, 198:262] = True
    depth[smear & ~animal & ~neighbour] = 60.0  # a depth edge's ramp, two pixels wide
    up = np.array([0.0, 0.0, -1.0])
    recon = _recon(layout, depth)
    got = ground_heights(recon, [animal, rle.encode(neighbour)], up)
    assert got[0] == pytest.approx(-70.0) and got[1] == pytest.approx(-70.0)
    # Inside the smear, the ring reads the ramp instead.
    assert ground_heights(recon, [animal], up, inner=1, outer=2)[0] > -70.0
    everywhere = np.ones((288, 512), bool)
    assert ground_heights(recon, [everywhere], up) == [None]
    assert ground_heights(recon, [], up) == []


def test_dropped_clusters_say_why():
    layout = Cut3rLayout.for_frame(512, 288)  # model pixels are video pixels
    depth = np.full((288, 512), 30.0)
    depth[10, 14] = 90.0  # one far point among five
    conf = np.full((288, 512), 5.0)
    conf[200:210, 200:210] = 1.2
    depth[50, 50] = np.inf  # a pixel without geometry
    masks = [np.zeros((288, 512), bool) for _ in range(5)]
    masks[1][0, :3] = True  # three points
    masks[2][10, 10:15] = True  # five, one far away
    masks[3][200:210, 200:210] = True  # all under-confident
    masks[4][50, 50:56] = True  # six, one of them infinite
    clusters = lift(_recon(layout, depth, conf), masks, LiftConfig(min_confidence=1.5))

    assert [c.dropped for c in clusters] == [
        "no points under the mask",
        "3 points under the mask (< 5)",
        "4 points after the IQR filter (< 5)",
        "no points under the mask",
        None,
    ]
    assert [(c.n_raw, c.n_points) for c in clusters] == [(0, 0), (3, 3), (5, 4), (0, 0), (5, 5)]
    assert all(c.centroid is None for c in clusters[:4])
    assert clusters[0].points_world.shape == (0, 3)
    assert np.isfinite(clusters[4].centroid).all()


def test_rle_and_bool_masks_give_the_same_clusters():
    layout = Cut3rLayout.for_frame(1280, 720)
    w, h = layout.model
    rng = np.random.default_rng(4)
    recon = _recon(layout, rng.uniform(20, 40, (h, w)))
    masks = _blobs(rng, 1280, 720, 4)
    from_bool = lift(recon, masks)
    from_rle = lift(recon, [rle.encode(m) for m in masks])
    for a, b in zip(from_bool, from_rle, strict=True):
        assert (a.n_raw, a.n_points, a.dropped) == (b.n_raw, b.n_points, b.dropped)
        np.testing.assert_array_equal(a.points_world, b.points_world)
        np.testing.assert_array_equal(a.centroid, b.centroid)


@pytest.mark.parametrize("corner", [False, True])
def test_a_mask_is_read_over_its_box_alike_from_rle_and_bool(corner):
    rng = np.random.default_rng(6)
    mask = np.zeros((37, 53), bool)
    mask[3:30, 9:41] = rng.random((27, 32)) < 0.3  # many runs
    mask[0, 0] = mask[-1, -1] = corner  # a first run of 0 and a last run of foreground
    mask[-1, 20] = mask[0, 21] = True  # a run wrapping into the next column
    y0, y1, x0, x1 = (0, 37, 0, 53) if corner else (0, 37, 9, 41)
    for given in (mask, rle.encode(mask)):
        box, crop = mask_crop(given)
        assert box == (y0, y1, x0, x1)
        np.testing.assert_array_equal(crop, mask[y0:y1, x0:x1])
    small = np.zeros((37, 53), bool)
    small[5:9, 11:30] = small[7, 30] = True
    assert mask_crop(rle.encode(small))[0] == mask_crop(small)[0] == (5, 9, 11, 31)
    assert mask_crop(rle.encode(np.zeros((4, 4), bool))) is None
    assert mask_crop(np.zeros((4, 4), bool)) is None


def test_a_mask_of_another_size_is_an_input_error():
    layout = Cut3rLayout.for_frame(1280, 720)
    recon = _recon(layout, np.full((288, 512), 10.0))
    with pytest.raises(InputError, match=r"mask 1 is \(288, 512\)"):
        lift(recon, [np.zeros((720, 1280), bool), np.zeros((288, 512), bool)])


@pytest.fixture(scope="module")
def zebras():
    scene = build_scene("zebra-crossing", 0, size=(240, 136))
    return render_frames(scene, [0, 60])


def test_exact_reconstruction_and_true_masks_put_centroids_on_the_animals(zebras):
    scene, flight = zebras.scene, zebras.scene.flight
    scale = 0.5  # reconstruction units per metre
    exact = dataclasses.replace(PRESETS["clean"], scale=scale)
    emulator = ReconstructionEmulator(exact, np.random.default_rng(0), cam2world=flight.cam2world,
                                      K=flight.K, width=flight.width, height=flight.height)
    checked = 0
    for f, frame in zebras.frames.items():
        view, _ = emulator.frame(f, frame.depth)
        recon = Reconstruction(f, view.depth, view.conf, view.cam2world, view.K, emulator.layout)
        boxes = scene_boxes(scene, f)
        recon_from_world = emulator.truth().recon_from_world[f]
        centers = boxes.center @ recon_from_world[:3, :3].T + recon_from_world[:3, 3]
        ids = [a.track_id for a in scene.animals]
        masks = [frame.labels == ANIMAL_BASE + i for i in ids]
        for k, cluster in enumerate(lift(recon, masks)):
            if masks[k].sum() < 20:
                continue  # a sliver at the image border says little about the body
            assert cluster.dropped is None
            # The visible surface's mean lies within a sixth of a body length of the box
            # centre, and nearer to it than to any other animal's.
            body_length = scale * boxes.dims[k].max()
            offsets = np.linalg.norm(centers - cluster.centroid, axis=1)
            assert offsets[k] < body_length / 6 and np.argmin(offsets) == k
            assert 0.5 * body_length < cluster.extent.max() < 1.2 * body_length
            checked += 1
    assert checked == 6


def test_the_confidence_threshold_drops_the_edge_band_of_the_realistic_preset(zebras):
    """The realistic preset smears depth across every discontinuity with confidence under
    1.5 there; a lift at CUT3R's demo threshold keeps none of those pixels, and at 1.0
    keeps them all."""
    scene, flight = zebras.scene, zebras.scene.flight
    emulator = ReconstructionEmulator(PRESETS["realistic"], np.random.default_rng(1),
                                      cam2world=flight.cam2world, K=flight.K,
                                      width=flight.width, height=flight.height)
    f = 60
    view, info = emulator.frame(f, zebras.frames[f].depth)
    recon = Reconstruction(f, view.depth, view.conf, view.cam2world, view.K, emulator.layout)
    masks = [zebras.frames[f].labels == ANIMAL_BASE + a.track_id for a in scene.animals]
    sources = emulator.layout.source_pixels()
    for mask, every, strict in zip(masks, lift(recon, masks, LiftConfig(iqr_factor=1e9)),
                                   lift(recon, masks, LiftConfig(iqr_factor=1e9,
                                                                 min_confidence=1.5)),
                                   strict=True):
        under = mask.ravel()[sources].reshape(view.depth.shape)
        band = under & info["band"]
        assert band.any()  # every animal stands in front of the ground
        assert every.n_raw == under.sum()
        assert np.all(view.conf[band] < 1.5)
        assert strict.n_raw == (under & (view.conf >= 1.5)).sum() <= (under & ~band).sum()
    with pytest.raises(InputError, match="min_confidence must be >= 1"):
        LiftConfig(min_confidence=0.5)
