"""Keyframe interpolation (the paper's Equation 4): LERP for centres and dims, SLERP for
rotations, all in the world frame with wxyz quaternions."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from wildlift.errors import InputError
from wildlift.geometry.checks import as_array
from wildlift.geometry.rotations import slerp


def lerp(a: np.ndarray, b: np.ndarray, alpha: float | np.ndarray) -> np.ndarray:
    """(1 - alpha) a + alpha b: ``a``, ``b`` (..., D) and ``alpha`` (...) broadcast to
    (..., D); alpha = 0 gives a, 1 gives b."""
    a = as_array(a, "a", (..., None))
    b = as_array(b, "b", (..., None))
    t = as_array(alpha, "alpha", (...,))[..., None]
    return (1 - t) * a + t * b


def interpolate_boxes(center0: np.ndarray, dims0: np.ndarray, quat0_wxyz: np.ndarray,
                      center1: np.ndarray, dims1: np.ndarray, quat1_wxyz: np.ndarray,
                      alpha: float | np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The box at ``alpha`` (...) between box 0 (alpha = 0) and box 1 (alpha = 1).

    Centres and dims (..., 3) are linear; rotations (..., 4) wxyz follow SLERP along the
    shorter arc (q and -q are one rotation), so they turn at constant angular speed by
    at most 180 degrees. All inputs broadcast; returns ``(center (..., 3), dims (..., 3),
    quat_wxyz (..., 4))``.
    """
    return (
        lerp(center0, center1, alpha),
        lerp(dims0, dims1, alpha),
        slerp(quat0_wxyz, quat1_wxyz, alpha),
    )


class KeyframeFill(NamedTuple):
    """Interpolated boxes of the M frames that lie strictly between two keyframes."""

    frames: np.ndarray
    """(M,) the frames filled, in the order given."""
    center: np.ndarray
    """(M, 3) world centres."""
    dims: np.ndarray
    """(M, 3) (length, width, height)."""
    quat_wxyz: np.ndarray
    """(M, 4) local-to-world rotations, unit wxyz."""


def keyframe_fill(frames: np.ndarray,
                  keyframes: Sequence[tuple[int, np.ndarray, np.ndarray, np.ndarray]]
                  ) -> KeyframeFill:
    """Interpolate ``frames (F,)`` between consecutive ``keyframes``.

    ``keyframes`` is a list of ``(frame, center (3,), dims (3,), quat_wxyz (4,))`` with
    strictly increasing frames. Each of ``frames`` strictly between two consecutive
    keyframes t1 < t2 gets `interpolate_boxes` at alpha = (t - t1) / (t2 - t1); frames at
    a keyframe or outside the keyframes' span are left out (the caller passes only the
    frames without an explicit edit of their own, docs/architecture.md §5.3).
    """
    t = as_array(frames, "frames", (None,))
    given = np.asarray(frames)  # returned with its own dtype (frame numbers are ints)
    if len(keyframes) < 2:
        empty = np.empty((0, 3))
        return KeyframeFill(given[:0], empty, empty.copy(), np.empty((0, 4)))
    key_t = as_array([k[0] for k in keyframes], "keyframe frames", (None,))
    if (np.diff(key_t) <= 0).any():
        raise InputError(f"keyframes must have strictly increasing frames, got {key_t.tolist()}")
    key_center = as_array([k[1] for k in keyframes], "keyframe centers", (None, 3))
    key_dims = as_array([k[2] for k in keyframes], "keyframe dims", (None, 3))
    key_quat = as_array([k[3] for k in keyframes], "keyframe quaternions", (None, 4))
    # Segment i spans keyframes i and i + 1; a frame on keyframe i is not strictly inside.
    segment = np.searchsorted(key_t, t, side="right") - 1
    inside = (segment >= 0) & (segment < len(key_t) - 1)
    inside[inside] &= t[inside] > key_t[segment[inside]]
    i = segment[inside]
    alpha = (t[inside] - key_t[i]) / (key_t[i + 1] - key_t[i])
    center, dims, quat = interpolate_boxes(key_center[i], key_dims[i], key_quat[i],
                                           key_center[i + 1], key_dims[i + 1],
                                           key_quat[i + 1], alpha)
    return KeyframeFill(given[inside], center, dims, quat)
