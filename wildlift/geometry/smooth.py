"""A track's path on the ground from its noisy per-frame positions: a constant-velocity
Kalman filter run forward, then the Rauch-Tung-Striebel smoother backward
(docs/architecture.md §6.10).

Each frame places an animal on its own (its range carries that frame's scale error), so
the raw positions jitter by about a metre from frame to frame, and a path drawn through
them is several times longer than the animal walked. The smoother weighs each position by
its own uncertainty and the animal's inertia, and bridges gaps by their duration.
"""

from __future__ import annotations

import numpy as np

from wildlift.geometry.checks import as_array

ACCELERATION = 0.1
"""Spectral density of the animals' acceleration, m^2/s^3: a walk that changes its speed by
about half a metre per second over a few seconds. Chosen on held-out simulator flights
(EVALUATION.md, "the map": 0.03, 0.1, 0.5 and 2 tried)."""


def smooth_path(times: np.ndarray, positions: np.ndarray, sigma: np.ndarray, *,
                acceleration: float = ACCELERATION) -> np.ndarray:
    """The smoothed positions (N, D) of ``positions (N, D)`` (metres, each axis on its own)
    at strictly increasing ``times (N,)`` seconds, each measured with standard deviation
    ``sigma (N,)`` metres, under constant velocity with white acceleration of density
    ``acceleration``."""
    t = as_array(times, "times", (None,))
    z = as_array(positions, "positions", (len(t), None))
    s = as_array(sigma, "sigma", (len(t),))
    if np.any(np.diff(t) <= 0):
        raise ValueError("times must be strictly increasing")
    if np.any(s <= 0) or acceleration <= 0:
        raise ValueError("sigma and acceleration must be positive")
    n, dims = z.shape
    if n < 2:
        return z.copy()
    mean = np.zeros((n, 2, dims))  # filtered [position, velocity] per axis
    cov = np.zeros((n, 2, 2))  # shared by the axes: same model, same noise
    ahead_mean = np.zeros((n, 2, dims))
    ahead_cov = np.zeros((n, 2, 2))
    mean[0, 0] = z[0]
    cov[0] = np.diag([s[0] ** 2, 4.0])  # at rest, give or take 2 m/s
    ahead_mean[0], ahead_cov[0] = mean[0], cov[0]
    for k in range(1, n):
        F = _transition(t[k] - t[k - 1])
        Q = _noise(t[k] - t[k - 1], acceleration)
        m, P = F @ mean[k - 1], F @ cov[k - 1] @ F.T + Q
        ahead_mean[k], ahead_cov[k] = m, P
        gain = P[:, 0] / (P[0, 0] + s[k] ** 2)
        mean[k] = m + np.outer(gain, z[k] - m[0])
        cov[k] = P - np.outer(gain, P[0])
    smoothed = mean.copy()
    for k in range(n - 2, -1, -1):
        F = _transition(t[k + 1] - t[k])
        C = cov[k] @ F.T @ np.linalg.inv(ahead_cov[k + 1])
        smoothed[k] = mean[k] + C @ (smoothed[k + 1] - ahead_mean[k + 1])
    return smoothed[:, 0]


def _transition(dt: float) -> np.ndarray:
    return np.array([[1.0, dt], [0.0, 1.0]])


def _noise(dt: float, q: float) -> np.ndarray:
    return q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])


def path_length(positions: np.ndarray) -> float:
    """The length of the polyline through ``positions (N, D)``."""
    p = as_array(positions, "positions", (None, None))
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
