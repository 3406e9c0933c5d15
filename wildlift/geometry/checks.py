"""Checks of array arguments at the pure core's entry (in the spirit of kornia's
``KORNIA_CHECK_SHAPE``): one place that says how a wrong shape or a NaN is refused."""

from __future__ import annotations

from types import EllipsisType

import numpy as np

from wildlift.errors import InputError


def as_array(value: object, name: str, shape: tuple[int | None | EllipsisType, ...]) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape`` (None: any size; leading ...: any
    dims), else an `InputError` naming ``name``, the shape wanted and the shape given.

    Every pure core checks its array arguments with it, so bad input fails the same way
    everywhere: ``as_array(points, "points_world", (None, 3))``.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} is not numeric: {exc}") from None
    leading = shape[:1] == (...,)
    want = shape[1:] if leading else shape
    got = arr.shape[arr.ndim - len(want) :]
    if (
        arr.ndim < len(want)
        or (not leading and arr.ndim != len(want))
        or any(w is not None and g != w for g, w in zip(got, want, strict=True))
    ):
        spec = ", ".join("..." if s is ... else "N" if s is None else str(s) for s in shape)
        raise InputError(f"{name} must have shape ({spec}), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{name} has NaN or infinite values")
    return arr


def unit(v: np.ndarray, name: str) -> np.ndarray:
    """``v (..., n)`` scaled to unit length along its last axis; an `InputError` naming
    ``name`` when one of its vectors has length zero."""
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    if (norm <= 0).any():
        raise InputError(f"{name} has a zero-length vector")
    return v / norm
