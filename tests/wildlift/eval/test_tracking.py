"""Our MOTChallenge export gives TrackEval's own answers on hand-checked sequences."""

from __future__ import annotations

import pytest

from wildlift.errors import InputError
from wildlift.eval.tracking import evaluate

BOX_A, BOX_B = (10, 10, 30, 30), (50, 50, 70, 70)


def _rows(ids_a, id_b, frames=10):
    return ([(f, ids_a(f), *BOX_A) for f in range(frames)]
            + [(f, id_b, *BOX_B) for f in range(frames)])


def test_perfect_tracks_score_one_whatever_the_ids():
    result = evaluate({"s": _rows(lambda f: 1, 2)}, {"s": _rows(lambda f: 7, 8)}, {"s": 10})
    assert result["s"]["MOTA"] == 1.0 and result["s"]["IDF1"] == 1.0
    assert result["s"]["HOTA"] == pytest.approx(1.0)


def test_one_identity_switch():
    result = evaluate({"s": _rows(lambda f: 1, 2)},
                      {"s": _rows(lambda f: 7 if f < 5 else 9, 8)}, {"s": 10})["s"]
    # 20 true boxes, 1 switch: MOTA = 1 - 1/20; IDF1 = 2 * 15 / (20 + 20).
    assert result["IDSW"] == 1 and result["MOTA"] == pytest.approx(0.95)
    assert result["IDF1"] == pytest.approx(0.75)
    assert (result["GT_IDs"], result["IDs"]) == (2, 3)


def test_missed_boxes_lower_recall_only():
    truth = {"s": _rows(lambda f: 1, 2)}
    predicted = {"s": [(f, 7, *BOX_A) for f in range(10)]}
    result = evaluate(truth, predicted, {"s": 10})["s"]
    assert result["Recall"] == pytest.approx(0.5) and result["Precision"] == 1.0
    assert result["MOTA"] == pytest.approx(0.5)


def test_sequences_must_agree():
    with pytest.raises(InputError, match="same sequences"):
        evaluate({"a": []}, {"b": []}, {"a": 1})
