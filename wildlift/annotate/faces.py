"""Semantic face labels: which box axis is the animal's front, back, left, right, top, bottom.

A labelling maps each name of `wildlift.geometry.FACES` to a signed box-local axis
('+x', '-x', '+y', '-y', '+z', '-z'). Labels are right-handed like the box itself:
left = top x front, which gives the default (docs/architecture.md §6.3) front +x, top +z,
left +y. A mirrored
triple (left = front x top) describes no real animal, so it is refused.
"""

from __future__ import annotations

from collections.abc import Mapping
from itertools import permutations, product

import numpy as np

from wildlift.errors import InputError
from wildlift.geometry import FACES
from wildlift.geometry.checks import as_array
from wildlift.geometry.rotations import is_rotation

AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
"""The signed box-local axes a face label can name."""

_VECTORS = {axis: np.eye(3)[i // 2] * (1.0 if i % 2 == 0 else -1.0) for i, axis in enumerate(AXES)}
_OPPOSITE = {"front": "back", "top": "bottom", "left": "right"}
# The 24 rotations that map box axes onto box axes (signed permutations, determinant +1).
_AXIS_ROTATIONS = np.array([
    m for perm in permutations(range(3)) for signs in product((1.0, -1.0), repeat=3)
    if np.linalg.det(m := np.eye(3)[:, list(perm)] * np.array(signs)) > 0
])


def _axis_of(vector: np.ndarray) -> str:
    """The signed axis name of a unit axis vector (3,)."""
    i = int(np.argmax(np.abs(vector)))
    return ("+" if vector[i] > 0 else "-") + "xyz"[i]


def _vector(name: str, axis: object) -> np.ndarray:
    if axis not in _VECTORS:
        raise InputError(f"face label {name}={axis!r} is not one of {', '.join(AXES)}")
    return _VECTORS[axis]


def complete_labels(front: str, top: str, left: str) -> dict[str, str]:
    """All six labels (FACES order) from the three a user assigns; back, bottom and right
    are the anti-parallel axes. InputError unless front, top and left are mutually
    perpendicular and right-handed (left = top x front)."""
    f, t, lf = _vector("front", front), _vector("top", top), _vector("left", left)
    if abs(f @ t) + abs(f @ lf) + abs(t @ lf) > 0:
        raise InputError(f"face labels front={front}, top={top}, left={left} must be three "
                         "perpendicular axes")
    if not np.array_equal(np.cross(t, f), lf):
        raise InputError(f"face labels front={front}, top={top}, left={left} are mirrored: "
                         f"left must be top x front = {_axis_of(np.cross(t, f))}")
    primary = {"front": front, "top": top, "left": left}
    labels = {**primary, **{_OPPOSITE[k]: _axis_of(-_VECTORS[v]) for k, v in primary.items()}}
    return {name: labels[name] for name in FACES}


def auto_labels() -> dict[str, str]:
    """The default labelling of a fitted box whose heading is known: front +x, top +z,
    left +y (docs/architecture.md §6.3). A fresh dict each call (views label thousands of
    frames with it)."""
    return dict(_AUTO)


_AUTO = complete_labels("+x", "+z", "+y")


def _checked(labels: Mapping[str, str]) -> dict[str, str]:
    """``labels`` completed from its front, top and left; InputError if the rest disagree."""
    missing = [k for k in ("front", "top", "left") if k not in labels]
    if missing:
        raise InputError(f"face labels lack {', '.join(missing)}")
    full = complete_labels(labels["front"], labels["top"], labels["left"])
    unknown = sorted(set(labels) - set(FACES))
    if unknown:
        raise InputError(f"unknown face names {unknown}; expected {', '.join(FACES)}")
    wrong = [f"{k}={v} (expected {full[k]})" for k, v in labels.items() if v != full[k]]
    if wrong:
        raise InputError(f"face labels are inconsistent: {', '.join(wrong)}")
    return full


def transfer_labels(labels: Mapping[str, str], rotation_from: np.ndarray,
                    rotation_to: np.ndarray) -> dict[str, str]:
    """Carry ``labels`` from one box's axes to another's through the world directions.

    ``rotation_from (3, 3)`` and ``rotation_to (3, 3)`` are the two boxes' local-to-world
    rotations (e.g. a labelled keyframe and the frame to label). Each labelled world
    direction goes to the target axis nearest it (maximal dot product), chosen jointly:
    of the 24 rotations that map box axes onto box axes, the one closest to
    R_to^T R_from, so the six labels stay a consistent right-handed set even when the
    boxes differ by about 45 degrees. Labels survive PCA permuting or flipping axes
    between frames. ``labels`` needs front, top and left; returns all six.
    """
    r_to = as_array(rotation_to, "rotation_to", (3, 3))
    return transfer_labels_many(labels, rotation_from, r_to[None])[0]


def transfer_labels_many(labels: Mapping[str, str], rotation_from: np.ndarray,
                         rotations_to: np.ndarray) -> list[dict[str, str]]:
    """`transfer_labels` to many boxes at once, ``rotations_to (N, 3, 3)``: one einsum
    picks each box's axis rotation, and each distinct one is turned into labels once (a
    relabelled 10,000-frame track has a handful)."""
    full = _checked(labels)
    r_from = as_array(rotation_from, "rotation_from", (3, 3))
    r_to = as_array(rotations_to, "rotations_to", (None, 3, 3))
    if not (is_rotation(r_from) and is_rotation(r_to)):
        raise InputError("rotation_from and rotation_to must be rotation matrices")
    relative = np.einsum("nji,jk->nik", r_to, r_from)  # from-box local -> each to-box local
    best = np.argmax(np.einsum("mij,nij->nm", _AXIS_ROTATIONS, relative), axis=1)
    by_rotation = {int(k): {name: _axis_of(_AXIS_ROTATIONS[k] @ _VECTORS[axis])
                            for name, axis in full.items()} for k in np.unique(best)}
    return [dict(by_rotation[int(k)]) for k in best]


def nearest_keyframe(frames: np.ndarray, keyframe_frames: np.ndarray) -> np.ndarray:
    """Index (F,) into ``keyframe_frames (K,)`` (strictly increasing, K >= 1) of the
    keyframe nearest each of ``frames (F,)`` in time: semantic-only interpolation takes
    its face labels from there. A frame midway between two keyframes takes the earlier
    one, so the result is deterministic and new labels take over just after the midpoint."""
    t = as_array(frames, "frames", (None,))
    keys = as_array(keyframe_frames, "keyframe_frames", (None,))
    if len(keys) == 0:
        raise InputError("nearest_keyframe needs at least one keyframe")
    if (np.diff(keys) <= 0).any():
        raise InputError(f"keyframe_frames must be strictly increasing, got {keys.tolist()}")
    later = np.clip(np.searchsorted(keys, t, side="left"), 0, len(keys) - 1)
    earlier = np.maximum(later - 1, 0)
    take_later = np.abs(keys[later] - t) < np.abs(t - keys[earlier])
    return np.where(take_later, later, earlier)
