"""The track smoother: a constant-velocity Kalman filter and RTS smoother."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wildlift.geometry.smooth import path_length, smooth_path


@settings(max_examples=30, deadline=None)
@given(speed=st.floats(0.0, 3.0), heading=st.floats(0, 2 * np.pi), seed=st.integers(0, 999))
def test_a_noisy_walk_comes_back_nearer_and_as_long(speed, heading, seed):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.08, 0.2, 200))
    truth = np.c_[np.cos(heading), np.sin(heading)] * speed * t[:, None]
    noisy = truth + rng.normal(0, 0.8, truth.shape)
    smoothed = smooth_path(t, noisy, np.full(len(t), 0.8))
    assert np.sqrt(np.mean((smoothed - truth) ** 2)) < 0.5 * np.sqrt(np.mean(
        (noisy - truth) ** 2))
    true_length = speed * (t[-1] - t[0])
    # The noise alone draws a path of a metre a frame; the smoothed one keeps a walk's
    # length (a standing animal still wanders a few metres under the default inertia).
    assert path_length(smoothed) < 0.1 * path_length(noisy) + true_length
    if speed >= 1.0:
        assert path_length(smoothed) == pytest.approx(true_length, rel=0.15)


def test_exact_positions_with_tiny_noise_stay_put():
    t = np.arange(20, dtype=float)
    path = np.c_[t * 1.5, -0.5 * t]
    np.testing.assert_allclose(smooth_path(t, path, np.full(20, 1e-4)), path, atol=1e-3)


def test_a_gap_is_bridged_by_its_duration():
    t = np.r_[np.arange(10.0), np.arange(30.0, 40.0)]
    path = np.c_[t, np.zeros(20)]  # 1 m/s east, 20 s unseen
    smoothed = smooth_path(t, path, np.full(20, 0.1))
    np.testing.assert_allclose(smoothed, path, atol=0.05)


def test_one_position_and_bad_input():
    np.testing.assert_array_equal(smooth_path([0.0], [[1.0, 2.0]], [0.5]), [[1.0, 2.0]])
    with pytest.raises(ValueError, match="increasing"):
        smooth_path([0.0, 0.0], [[0, 0], [1, 1]], [1, 1])
    with pytest.raises(ValueError, match="positive"):
        smooth_path([0.0, 1.0], [[0, 0], [1, 1]], [0, 1])
