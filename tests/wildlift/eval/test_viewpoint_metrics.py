"""The viewpoint figures on a hand-checked example of two samples of five faces."""

from __future__ import annotations

import numpy as np
import pytest

from wildlift.errors import InputError
from wildlift.eval.viewpoints import OcclusionPairs, ViewpointScores, classification

FACES = ["front", "back", "left", "right", "top"]
# sample A (frame 0): truth front, left, top; ours adds right (a shallow false positive)
# sample B (frame 1): truth back, right, top (left at 0.05 is under the 0.1 threshold)
TRUE_COS = [0.5, -0.5, 0.3, -0.3, 0.8, -0.2, 0.4, 0.05, 0.6, 0.9]
OURS_COS = [0.4, -0.4, 0.12, 0.15, 0.7, -0.1, 0.3, 0.0, 0.5, 0.8]


def _scores(true_cos=TRUE_COS, ours_cos=OURS_COS):
    cos = np.array(ours_cos)
    empty = OcclusionPairs(*(np.zeros(0) for _ in range(4)))
    return ViewpointScores(np.array(["zebra"] * 10), np.array(FACES * 2), cos > 0.1,
                           np.array(true_cos) > 0, cos, np.array(true_cos), empty, 0,
                           np.array([0] * 5 + [1] * 5), np.array([1] * 10))


def test_figures_match_the_hand_count():
    got = classification(_scores())
    assert got["n"] == 10 and got["samples"] == 2
    assert got["accuracy"] == pytest.approx(0.9)
    assert got["subset_accuracy"] == pytest.approx(0.5)
    assert got["mean_iou"] == pytest.approx((3 / 4 + 1) / 2)
    assert got["precision"] == pytest.approx(6 / 7) and got["recall"] == 1.0
    assert got["f1"] == pytest.approx({"front": 1.0, "back": 1.0, "left": 1.0,
                                       "right": 2 / 3, "top": 1.0})
    assert got["macro_f1"] == pytest.approx((4 + 2 / 3) / 5)
    # one discordant pair: A's left (true, 0.12) under A's right (false, 0.15) of 6 x 4
    assert got["auc_all"] == pytest.approx(23 / 24)
    assert got["auc"]["top"] is None  # top is always truly visible here
    assert got["auc"]["right"] == pytest.approx(1.0)


def test_a_face_never_visible_has_no_f1():
    true_cos = [c if i % 5 else -1.0 for i, c in enumerate(TRUE_COS)]  # no front ever
    got = classification(_scores(true_cos=true_cos))
    assert got["f1"]["front"] is None
    assert got["macro_f1"] == pytest.approx(np.mean([v for v in got["f1"].values()
                                                     if v is not None]))


def test_no_decisions_is_an_error():
    empty = OcclusionPairs(*(np.zeros(0) for _ in range(4)))
    nothing = ViewpointScores(*(np.zeros(0) for _ in range(6)), empty, 0, np.zeros(0),
                              np.zeros(0))
    with pytest.raises(InputError, match="no viewpoint decisions"):
        classification(nothing)
