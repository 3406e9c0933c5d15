"""The boxes automatic boxes are scored against: the truth carried into the
reconstruction, and the box a person would draw on the reconstruction."""

from __future__ import annotations

import numpy as np
import pytest

from wildlift.eval.boxes import (
    body_surface,
    reconstruction_boxes,
    reconstruction_truth,
    synthetic_reconstruction_truth,
    true_boxes_in_recon,
)
from wildlift.geometry import OrientedBoxes
from wildlift.geometry.iou import iou_3d
from wildlift.rt.track import TrackerConfig
from wildlift.sim import PRESETS, SimOptions, simulate
from wildlift.sim.species import ellipsoid_extent


def _random_rotations(rng, n):
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


@pytest.mark.parametrize("seed", range(5))
def test_the_surface_reaches_the_body_s_extent_along_the_given_axes(seed):
    rng = np.random.default_rng(seed)
    parts = 6
    centers = rng.normal(0, 1, (parts, 3))
    rotations = _random_rotations(rng, parts)
    semi = rng.uniform(0.1, 1.0, (parts, 3))
    axes = _random_rotations(rng, 1)[0].T  # three orthonormal rows
    points = body_surface(centers, rotations, semi, axes)
    low, high = ellipsoid_extent(centers, rotations, semi, axes)
    along = points @ axes.T
    assert np.allclose(along.min(axis=0), low) and np.allclose(along.max(axis=0), high)
    # Every point lies on one of the ellipsoids' surfaces.
    local = np.einsum("pji,pnj->pni", rotations,
                      points.reshape(parts, -1, 3) - centers[:, None, :]) / semi[:, None, :]
    assert np.allclose(np.linalg.norm(local, axis=-1), 1.0)


@pytest.fixture(scope="module", params=["clean", "realistic"])
def flight(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("boxes") / request.param
    # At CUT3R's own size: smaller videos are upsampled, and the emulator's principal
    # point at the model image's centre then sits half a pixel off the true one, a
    # frame-wide shift that the reconstruction box rightly follows.
    simulate(out, "rhino-solo", 3, frames=12, size=(512, 288),
             options=SimOptions(reconstruction=PRESETS[request.param]))
    return request.param, out


def _true(flight, frames, truth):
    boxes = [true_boxes_in_recon(flight, f, [1], truth=truth) for f in frames]
    return OrientedBoxes(np.concatenate([b.center for b in boxes]),
                         np.concatenate([b.dims for b in boxes]),
                         np.concatenate([b.quat_wxyz for b in boxes]))


def test_the_reconstruction_box_is_the_true_box_without_distortion(flight):
    preset, path = flight
    frames = list(range(12))
    for truth in (reconstruction_truth(path), synthetic_reconstruction_truth(path, seed=4)):
        seen = reconstruction_boxes(path, frames, [1] * 12, truth=truth)
        iou = iou_3d(seen, _true(path, frames, truth))
        if preset == "clean":
            assert np.all(iou > 0.99)
        else:
            # The frame-wide field moves the body along the rays by a few per cent of
            # its distance, far more than its size: the two boxes part.
            assert np.median(iou) < 0.9
            assert truth.depth_field is not None


def test_the_flight_records_its_preset_and_field(flight):
    preset, path = flight
    truth = reconstruction_truth(path)
    assert (truth.depth_field is not None) == (preset == "realistic")
    if preset == "realistic":
        assert truth.depth_field.shape[0] == 12 and np.std(truth.depth_field) > 0.01


@pytest.mark.slow
def test_boxes_of_merged_tracks_are_scored_against_their_own_fits(tmp_path):
    """After a merge a box keeps the tracker's track it was fitted to (det_track_id):
    the raw fit it is compared with is found by that, not by its new track id."""
    from support.sim import fitted_store

    from wildlift.annotate.service import merge
    from wildlift.eval.boxes import score_video
    from wildlift.service import open_for_reading

    flight, store = tmp_path / "flight", tmp_path / "store"
    simulate(flight, "zebra-crossing", 0, frames=40, size=(512, 288))  # a track ends, one begins
    fitted_store(flight, store, "v", TrackerConfig.paper())  # it splits one animal in two
    with open_for_reading(store) as opened:
        spans = opened.query("SELECT track_id, min(frame) AS a, max(frame) AS b FROM boxes "
                             "GROUP BY track_id ORDER BY track_id").to_pylist()
    pair = next((x, y) for x in spans for y in spans
                if x["track_id"] < y["track_id"] and (x["b"] < y["a"] or y["b"] < x["a"]))
    truth = synthetic_reconstruction_truth(flight)
    before = score_video(store, "v", flight, truth=truth)
    merge(store, "v", pair[0]["track_id"], pair[1]["track_id"])
    after = score_video(store, "v", flight, truth=truth)
    assert len(after) == len(before)
    assert sorted(after.iou.tolist()) == pytest.approx(sorted(before.iou.tolist()))
