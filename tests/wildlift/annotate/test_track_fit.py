"""The track-level fit: its pure parts on cases with known answers, and whole tracks of
a known box seen from a moving camera."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wildlift.annotate.fit import ClusterFit
from wildlift.annotate.priors import SPECIES_SIZE_M, head_evidence, proportions, size_prior
from wildlift.annotate.track_fit import (
    FitSettings,
    chain_argmin,
    fit_track,
    frame_view,
    horizontal_axis,
    rts_smooth,
    silhouette_agreement,
    weighted_median,
)
from wildlift.errors import InputError
from wildlift.eval.boxes import yaw_error_deg
from wildlift.geometry import OrientedBoxes
from wildlift.geometry.iou import iou_3d

PROPERTY = settings(max_examples=30, deadline=None)
UP = np.array([0.0, 0.0, 1.0])


def yaw_rotation(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def visible_surface(center: np.ndarray, dims: np.ndarray, rotation: np.ndarray,
                    eye: np.ndarray, rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    """Points on the near side of the ellipsoid inscribed in the box, uniform over its
    outline as a camera at ``eye`` sees it (one per pixel): the unit sphere's disk across
    A^-1 d is mapped by A = R diag(dims / 2), which keeps uniform uniform."""
    A = rotation @ np.diag(dims / 2)
    d = (center - eye) / np.linalg.norm(center - eye)
    normal = np.linalg.solve(A, d)
    normal /= np.linalg.norm(normal)
    e1 = np.cross(normal, [0.0, 0.0, 1.0] if abs(normal[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    r, phi = np.sqrt(rng.uniform(0, 1, n)), rng.uniform(0, 2 * np.pi, n)
    u, v = r * np.cos(phi), r * np.sin(phi)
    sphere = u[:, None] * e1 + v[:, None] * e2 - np.sqrt(1 - r ** 2)[:, None] * normal
    return center + sphere @ A.T


def box_track(rng: np.random.Generator, *, frames: int = 30, dims=(2.4, 0.6, 1.6),
              yaw0: float = 0.4, turn: float = 0.01, speed: float = 0.05,
              depth_noise: float = 0.0, bearing_step: float = 0.05
              ) -> tuple[list[ClusterFit], list[tuple]]:
    """An ellipsoidal body (its box ``dims``) walking along its length, seen from a drone
    circling it at ~40 m, 45 degrees down; ``depth_noise`` moves each point along its
    ray (std, world units)."""
    dims = np.asarray(dims, float)
    fits, truth = [], []
    position = np.zeros(3)
    for i in range(frames):
        yaw = yaw0 + turn * i
        R = yaw_rotation(yaw)
        position = position + speed * R[:, 0]
        center = position + np.array([0.0, 0.0, dims[2] / 2])
        bearing = bearing_step * i
        eye = center + 28.0 * np.array([np.cos(bearing), np.sin(bearing), 1.0])
        points = visible_surface(center, dims, R, eye, rng)
        if depth_noise:
            rays = (points - eye) / np.linalg.norm(points - eye, axis=1, keepdims=True)
            points = points + rays * rng.normal(0, depth_noise, (len(points), 1))
        fits.append(ClusterFit(i, i, 1, points, len(points), UP, None, eye))
        truth.append((center, dims, R))
    return fits, truth


def scores(boxes, truth) -> tuple[np.ndarray, np.ndarray]:
    fitted = OrientedBoxes.from_matrices(np.array([b.box.center for b in boxes]),
                                         np.array([b.box.dims for b in boxes]),
                                         np.array([b.box.rotation for b in boxes]))
    true = OrientedBoxes.from_matrices(np.array([c for c, _, _ in truth]),
                                       np.array([d for _, d, _ in truth]),
                                       np.array([R for _, _, R in truth]))
    return iou_3d(fitted, true), yaw_error_deg(fitted.rotation, true.rotation)


def test_a_known_body_is_recovered_from_its_visible_half():
    fits, truth = box_track(np.random.default_rng(1))
    boxes = fit_track(fits, species="zebra")
    iou, yaw = scores(boxes, truth)
    assert len(boxes) == len(fits)
    # A rounded body reaches its extents only at its rim, which the trimmed extents cut:
    # the dims come out 10-20 % short (docs/fitting.md §2), so IoU stays near 0.6.
    assert np.median(iou) > 0.5 and iou.min() > 0.45
    assert np.allclose(boxes[0].box.dims, truth[0][1], rtol=0.25)
    assert yaw.max() < 5
    # The heading follows the motion: the length axis points the way the box walks.
    fronts = np.array([b.box.rotation[:, 0] for b in boxes])
    assert np.all(np.sum(fronts * np.array([R[:, 0] for _, _, R in truth]), axis=1) > 0.9)
    # One size for the whole track.
    assert np.ptp(np.array([b.box.dims for b in boxes]), axis=0).max() < 1e-9


def test_the_amodal_centre_and_track_dims_are_what_recover_it():
    fits, truth = box_track(np.random.default_rng(2))
    on = np.median(scores(fit_track(fits), truth)[0])
    off = np.median(scores(fit_track(fits, FitSettings(amodal=False)), truth)[0])
    assert off < on - 0.05
    # Circled once with depth error along the rays: each frame's extents stretch along
    # its view; the track's dims come from the frames that see each axis across it.
    fits, truth = box_track(np.random.default_rng(2), depth_noise=0.3, bearing_step=0.2)
    on = np.median(scores(fit_track(fits), truth)[0])
    off = np.median(scores(fit_track(fits, FitSettings(track_dims=False)), truth)[0])
    assert off < on - 0.05


def centre_error(fits, settings, truth) -> float:
    boxes = fit_track(fits, settings, species="zebra")
    return float(np.median([np.linalg.norm(b.box.center - c)
                            for b, (c, _, _) in zip(boxes, truth, strict=True)]))


def test_the_ground_around_the_mask_places_a_surface_that_sits_too_far():
    # Each frame's surface lies 0.6 m too far along its rays (a depth edge's smear): the
    # near surface carries the box with it; the ground around the mask (height 0, where
    # the animal stands) does not.
    fits, truth = box_track(np.random.default_rng(4))
    far = []
    for f in fits:
        rays = (f.points_world - f.eye) / np.linalg.norm(f.points_world - f.eye, axis=1,
                                                          keepdims=True)
        far.append(dataclasses.replace(f, points_world=f.points_world + 0.6 * rays,
                                       ground=0.0))
    surface = centre_error(far, FitSettings(), truth)
    half = centre_error(far, FitSettings(ground_range=0.5), truth)
    ground = centre_error(far, FitSettings(ground_range=1.0), truth)
    assert surface > 0.45 and ground < half < surface
    boxes = fit_track(far, FitSettings(ground_range=1.0), species="zebra")
    assert np.allclose([b.box.center[2] - b.box.dims[2] / 2 for b in boxes], 0.0, atol=1e-9)
    # What is left is the fitted height's own shortfall (§2): half of it, along a sight
    # line 45 degrees down.
    short = (truth[0][1][2] - boxes[0].box.dims[2]) / 2
    assert ground == pytest.approx(short * np.sqrt(2), rel=0.1)
    # Frames without ground keep the near surface.
    no_ground = [dataclasses.replace(f, ground=None) for f in far]
    assert centre_error(no_ground, FitSettings(ground_range=1.0), truth) == \
        pytest.approx(surface)


def test_depth_noise_along_the_rays_leaves_the_yaw_chosen_over_the_track():
    fits, truth = box_track(np.random.default_rng(3), depth_noise=0.4)
    _, yaw_track = scores(fit_track(fits), truth)
    _, yaw_frame = scores(fit_track(fits, FitSettings(smooth_yaw=False)), truth)
    assert np.mean(yaw_track) <= np.mean(yaw_frame)
    assert np.median(yaw_track) < 15


def headed_body(rng: np.random.Generator, *, giraffe: bool = False, n: int = 3000
                ) -> np.ndarray:
    """Box-local points (x front, z up) of a torso with a head: held forward beyond the
    torso (a zebra), or raised on a neck above the front legs (a giraffe)."""
    torso = rng.uniform(-1, 1, (n, 3)) * np.array([0.8, 0.25, 0.35])
    if giraffe:
        head = rng.normal(0, 1, (n // 4, 3)) * 0.12 + np.array([0.7, 0.0, 1.6])
    else:
        head = rng.normal(0, 1, (n // 5, 3)) * 0.1 + np.array([1.3, 0.0, 0.2])
    return np.vstack([torso, head])


def test_head_evidence_points_at_the_head_for_the_species_with_a_cue():
    rng = np.random.default_rng(11)
    dims = np.array([2.4, 0.6, 1.6])
    mirror = np.diag([-1.0, -1.0, 1.0])  # the same body turned round
    for species, giraffe in (("zebra", False), ("Rhino", False), ("giraffe", True)):
        body = headed_body(rng, giraffe=giraffe)
        assert head_evidence(body, dims, species) > 0.5, species
        assert head_evidence(body @ mirror, dims, species) < -0.5, species
    body = headed_body(rng)
    # No cue for a class without a prior, none from 7 points.
    assert head_evidence(body, dims, "okapi") == head_evidence(body, dims, None) == 0.0
    assert head_evidence(body[:7], dims, "zebra") == 0.0
    # A symmetric body says little.
    assert abs(head_evidence(rng.normal(0, 1, (4000, 3)), dims, "zebra")) < 0.2


def test_a_standing_animal_faces_its_head_where_motion_says_nothing():
    rng = np.random.default_rng(12)
    body = headed_body(rng, n=1500) * 2.0
    fits, fronts = [], []
    R, center = yaw_rotation(0.3), np.array([0.0, 0.0, 1.0])
    eye = center + 28.0 * np.array([1.0, 0.4, 1.0])
    for i in range(20):  # the drone hovers; each frame sees its own pixels' noise
        points = center + (body + rng.normal(0, 0.01, body.shape)) @ R.T
        fits.append(ClusterFit(i, i, 1, points, len(points), UP, None, eye))
        fronts.append(R[:, 0])
    on = fit_track(fits, species="zebra")
    off = fit_track(fits, FitSettings(head_weight=0.0), species="zebra")
    dots = np.array([b.box.rotation[:, 0] @ f for b, f in zip(on, fronts, strict=True)])
    assert (dots > 0.9).all()
    assert min(b.heading_confidence for b in on) > 0.9
    assert max(b.heading_confidence for b in off) < 0.1


def test_silhouette_agreement_is_one_for_the_outline_and_less_for_a_wrong_box():
    rng = np.random.default_rng(13)
    dims, R = np.array([2.4, 0.6, 1.6]), yaw_rotation(0.7)
    eye = np.array([20.0, 5.0, 28.0])
    corners = (rng.uniform(-0.5, 0.5, (20000, 3)) * dims) @ R.T
    view = frame_view(corners, eye, trim=0.0)
    assert silhouette_agreement(view, R, dims) > 0.9
    assert silhouette_agreement(view, R, dims * [2.0, 1.0, 1.0]) < 0.85
    assert silhouette_agreement(view, yaw_rotation(0.7 + np.pi / 2), dims) < 0.85


def test_fit_track_refuses_frames_out_of_order_and_skips_tiny_clusters():
    fits, _ = box_track(np.random.default_rng(4), frames=5)
    with pytest.raises(InputError, match="frame order"):
        fit_track(fits[::-1])
    tiny = dataclasses.replace(fits[2], points_world=fits[2].points_world[:3])
    assert [b.frame for b in fit_track([*fits[:2], tiny, *fits[3:]])] == [0, 1, 3, 4]
    assert fit_track([]) == []


def test_settings_are_checked():
    for bad in ({"yaw_from": "mask"}, {"turn_deg": 0}, {"motion_window": 0},
                {"range_quantile": 1.0}, {"trim": 0.5}, {"smoothing": 0},
                {"head_weight": -1.0}, {"head_across": -1.0}, {"ground_range": 1.5},
                {"ground_range": -0.1}):
        with pytest.raises(InputError):
            FitSettings(**bad)
    assert FitSettings().to_dict()["yaw_from"] == "points"
    parsed = FitSettings.parse(["amodal=false", "turn-deg=5", "yaw_from=silhouette"])
    assert (parsed.amodal, parsed.turn_deg, parsed.yaw_from) == (False, 5.0, "silhouette")
    for bad in (["amodal"], ["colour=red"], ["turn_deg=fast"], ["amodal=maybe"]):
        with pytest.raises(InputError, match="fit option"):
            FitSettings.parse(bad)


@PROPERTY
@given(st.floats(0, np.pi), st.floats(1.5, 4.0), st.floats(0.2, 0.8))
def test_horizontal_axis_finds_the_length_of_a_flat_cloud(yaw, length, width):
    rng = np.random.default_rng(0)
    local = rng.uniform(-0.5, 0.5, (2000, 3)) * np.array([length, width, 1.0])
    axis, elongation = horizontal_axis(local @ yaw_rotation(yaw).T, UP)
    assert abs(axis @ yaw_rotation(yaw)[:, 0]) > np.cos(np.radians(3))
    assert elongation == pytest.approx(1 - (width / length) ** 2, abs=0.1)


def test_frame_view_measures_the_outline_at_the_clusters_distance():
    rng = np.random.default_rng(5)
    eye = np.array([0.0, 0.0, 0.0])
    # A flat square 2 x 2 facing the camera at distance 50, its depth scrambled along the
    # rays: the outline does not change, because every point keeps its ray.
    square = np.column_stack([rng.uniform(-1, 1, (4000, 2)), np.full(4000, 50.0)])
    scrambled = square * rng.uniform(0.8, 1.2, (4000, 1))
    for points in (square, scrambled):
        view = frame_view(points, eye, trim=0.0)
        assert view.extents[0] == pytest.approx(2.0, rel=0.05)
        assert view.extents.max() == pytest.approx(2 * np.sqrt(2), rel=0.05)
    with pytest.raises(InputError, match="at least 4"):
        frame_view(square[:3], eye)


def test_rts_smooth_recovers_a_constant_velocity_track():
    rng = np.random.default_rng(6)
    t = np.arange(200.0)
    truth = np.column_stack([0.1 * t, -0.05 * t + 3])
    noisy = truth + rng.normal(0, 0.5, truth.shape)
    smoothed = rts_smooth(t, noisy, np.full(200, 0.25), 1e-6)
    assert np.sqrt(np.mean((smoothed - truth) ** 2)) < 0.1
    assert np.sqrt(np.mean((noisy - truth) ** 2)) > 0.4
    # A gap in time is bridged by the velocity.
    kept = np.r_[0:80, 120:200]
    bridged = rts_smooth(t[kept], noisy[kept], np.full(160, 0.25), 1e-6)
    assert np.abs(bridged - truth[kept]).max() < 0.5
    with pytest.raises(InputError):
        rts_smooth(t[::-1], noisy, np.full(200, 0.25), 1e-6)


def test_chain_argmin_trades_misfit_against_turns_exactly():
    # Bin 0 is best everywhere but frame 2, where bin 10 is slightly better: a costly turn
    # is not worth it, a cheap one is.
    unary = np.zeros((5, 20)) + 1.0
    unary[:, 0] = 0.0
    unary[2, 0], unary[2, 10] = 1.0, 0.0
    assert chain_argmin(unary, np.ones(4), 1.0).tolist() == [0, 0, 0, 0, 0]
    assert chain_argmin(unary, np.ones(4), 1e-4).tolist() == [0, 0, 10, 0, 0]
    # Yaw wraps at 180 degrees: bin 19 is next to bin 0.
    wrap = np.ones((2, 20))
    wrap[0, 19], wrap[1, 0] = 0.0, 0.0
    assert chain_argmin(wrap, np.ones(1), 0.4).tolist() == [19, 0]


def test_weighted_median():
    assert weighted_median(np.array([1.0, 2.0, 10.0]), np.array([1.0, 1.0, 1.0])) == 2.0
    assert weighted_median(np.array([1.0, 2.0, 10.0]), np.array([0.0, 0.0, 1.0])) == 10.0
    assert weighted_median(np.array([1.0, 2.0, 3.0]), np.zeros(3)) == 2.0


def test_size_priors_are_plausible_and_unknown_species_have_none():
    for species, (length, width, height) in SPECIES_SIZE_M.items():
        assert length > width > 0 and height > 0, species
    assert proportions("Zebra")[0] == 1.0
    assert size_prior("okapi") is None and proportions(None) is None


def test_metric_scale_is_the_median_ratio_of_altitude_to_camera_height():
    from wildlift.annotate.scale import MIN_FRAMES, metric_scale

    heights = {f: 40.0 * (1 + 0.01 * (-1) ** f) for f in range(20)}
    altitude = {f: 32.0 for f in range(20)}
    scale = metric_scale(heights, altitude)
    assert scale.metres_per_unit == pytest.approx(0.8, rel=0.011) and scale.n_frames == 20
    assert 0 < scale.spread < 0.02
    # Frames on the ground, without altitude or with the camera under the ground say nothing.
    altitude.update({0: 0.5, 1: None, 2: float("nan")})
    heights[3] = -1.0
    assert metric_scale(heights, altitude).n_frames == 16
    few = {f: 40.0 for f in range(MIN_FRAMES - 1)}
    assert metric_scale(few, {f: 30.0 for f in few}) is None
