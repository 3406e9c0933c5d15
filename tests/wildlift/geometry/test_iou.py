from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wildlift.geometry import OrientedBoxes, axis_angle_to_matrix, matrix_to_quat
from wildlift.geometry.iou import iou_3d


def _box(center, dims, axis=(0, 0, 1), angle=0.0) -> OrientedBoxes:
    R = axis_angle_to_matrix(np.asarray(axis, float) / np.linalg.norm(axis), angle)
    return OrientedBoxes(np.asarray([center], float), np.asarray([dims], float),
                         matrix_to_quat(R)[None])


def test_identical_disjoint_and_touching_boxes():
    a = _box((0, 0, 0), (2, 1, 1))
    assert iou_3d(a, a)[0] == pytest.approx(1.0)
    assert iou_3d(a, _box((5, 0, 0), (2, 1, 1)))[0] == 0.0
    assert iou_3d(a, _box((2, 0, 0), (2, 1, 1)))[0] == pytest.approx(0.0, abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(shift=st.tuples(*[st.floats(-1.5, 1.5)] * 3),
       dims=st.tuples(*[st.floats(0.5, 3.0)] * 3))
def test_axis_aligned_boxes_match_the_closed_form(shift, dims):
    a = _box((0, 0, 0), dims)
    b = _box(shift, dims)
    overlap = np.clip(np.asarray(dims) - np.abs(shift), 0, None).prod()
    volume = np.prod(dims)
    assert iou_3d(a, b)[0] == pytest.approx(overlap / (2 * volume - overlap), abs=1e-9)


def test_a_square_box_turned_a_quarter_is_itself():
    a = _box((0, 0, 0), (1, 1, 2))
    b = _box((0, 0, 0), (1, 1, 2), angle=np.pi / 2)
    assert iou_3d(a, b)[0] == pytest.approx(1.0)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_oriented_boxes_agree_with_monte_carlo(seed):
    rng = np.random.default_rng(seed)
    a = _box(rng.normal(0, 0.3, 3), rng.uniform(0.5, 2, 3), rng.normal(size=3),
             rng.uniform(0, np.pi))
    b = _box(rng.normal(0, 0.3, 3), rng.uniform(0.5, 2, 3), rng.normal(size=3),
             rng.uniform(0, np.pi))
    points = rng.uniform(-3, 3, (200_000, 3))
    inside_a, inside_b = a.contains(points)[0], b.contains(points)[0]
    union = (inside_a | inside_b).sum()
    estimate = (inside_a & inside_b).sum() / union
    sigma = np.sqrt(estimate * (1 - estimate) / union) + 1e-3
    assert iou_3d(a, b)[0] == pytest.approx(estimate, abs=5 * sigma)
    assert iou_3d(b, a)[0] == pytest.approx(iou_3d(a, b)[0])
