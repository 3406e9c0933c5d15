"""Automatic boxes on a small simulated flight, scored against the simulator's truth.

One flight (zebra-herd, seed 0, 40 frames at 320x180, the ``harsh`` reconstruction preset
these figures were measured under) runs through the whole stage into a
store (ingest with its SRT, the synthetic reconstruction and segmentation, lifting and
tracking), then `fit_video`; `wildlift.eval.boxes` matches each box to its true animal
and carries the true box into the reconstruction.

Measured when this test was written (it is deterministic), with the fit's default depth
median of 5 pixels: 194 boxes, every one matched; heading flips 52 % with PCA's own signs
and 7.7 % after the proposal (1 % of the boxes have their length along the true width);
median 3D IoU 0.40 (19 % of boxes at >= 0.5, 93 % at >= 0.25). Without the depth median:
flips 8.2 %, median IoU 0.31, 8 % at >= 0.5. The bounds below leave margin for numerical
differences between platforms, not for a regression of the fit.

zebra-crossing, the smaller flight one might pick first, is a poor check of the heading:
its two zebras walk shoulder to shoulder (merged detections) and the third barely moves,
so at 30 frames the proposal leaves 39 % flips (PCA's signs: 35 %), with half the boxes
swapped length for width.
"""

from __future__ import annotations

import numpy as np
import pytest
from support.sim import fitted_store

from wildlift import service as store_service
from wildlift.eval.boxes import flip_rate, score_video, synthetic_reconstruction_truth
from wildlift.sim import PRESETS, SimOptions, simulate

SCENARIO, FRAMES, SIZE = "zebra-herd", 40, (320, 180)
MAX_FLIPS = 0.15  # measured 0.015 (0.077 with the per-frame fit)
MIN_MEDIAN_IOU = 0.33  # measured 0.42 (0.40 with the per-frame fit; 0.31 without the depth median)


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    work = tmp_path_factory.mktemp("annotate-sim")
    flight, store = work / "flight", work / "store"
    simulate(flight, SCENARIO, 0, frames=FRAMES, size=SIZE,
             options=SimOptions(reconstruction=PRESETS["harsh"]))
    return flight, store, fitted_store(flight, store, "v")


def _query(store, sql: str) -> list[dict]:
    with store_service.open_for_reading(store) as opened:
        return opened.query(sql).to_pylist()


@pytest.mark.slow
def test_every_tracked_detection_gets_a_box(fitted):
    _, store, result = fitted
    assert result.up == "gimbal" and result.n_skipped == 0
    tracked = {(r["frame"], r["track_id"]) for r in _query(
        store, "SELECT frame, track_id FROM detections WHERE video_id = 'v' AND track_id IS "
        "NOT NULL AND dropped IS NULL")}
    boxes = _query(store, "SELECT frame, track_id, source, l, w, h FROM boxes "
                   "WHERE video_id = 'v'")
    assert tracked and {(b["frame"], b["track_id"]) for b in boxes} == tracked
    assert result.n_boxes == len(boxes)
    assert {b["source"] for b in boxes} == {"auto"}
    assert all(min(b["l"], b["w"], b["h"]) > 0 for b in boxes)


@pytest.mark.slow
def test_heading_and_iou_against_the_truth(fitted):
    flight, store, _ = fitted
    scores = score_video(store, "v", flight, truth=synthetic_reconstruction_truth(flight))
    assert scores.unmatched == 0 and len(scores) > 100
    before = float(np.mean(scores.dot_raw < 0))
    after = float(np.mean(scores.dot_fitted < 0))
    assert after < before or after == 0.0, (before, after)
    assert after < MAX_FLIPS, after
    assert float(np.median(scores.iou)) > MIN_MEDIAN_IOU, np.median(scores.iou)


@pytest.mark.slow
def test_face_labels_are_automatic_with_front_along_x(fitted):
    _, store, _ = fitted
    labels = _query(store, "SELECT front, back, \"left\", \"right\", top, bottom, source "
                    "FROM face_labels WHERE video_id = 'v'")
    n_boxes = _query(store, "SELECT count(*) AS n FROM boxes WHERE video_id = 'v'")[0]["n"]
    assert len(labels) == n_boxes
    assert {tuple(r.values()) for r in labels} == {("+x", "-x", "+y", "-y", "+z", "-z", "auto")}


def test_flip_rate_counts_length_axes_against_the_front():
    front = np.eye(3)
    flipped = np.diag([-1.0, -1.0, 1.0])
    assert flip_rate(np.stack([front, flipped, front, front]), np.stack([front] * 4)) == 0.25
