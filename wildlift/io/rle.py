"""COCO run-length encoding of binary masks, byte-identical to pycocotools.

An RLE is ``{"size": [H, W], "counts": ...}``. The runs alternate background and
foreground over the column-major (Fortran) flattening of the (H, W) mask, starting with
background (a first run of 0 when pixel (0, 0) is set). ``counts`` is either that list of
ints ("uncompressed RLE") or pycocotools' compressed string: each run from the fourth on
is replaced by its difference to the run two before, and every value is written as
little-endian 5-bit groups in two's complement, one char per group (``chr(48 + group)``,
``| 0x20`` on all but a value's last group, whose bit ``0x10`` is the sign).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from wildlift.errors import InputError, shown

_OFFSET = 48  # '0': the compressed alphabet is chr(48) .. chr(111)
_MORE = 0x20  # continuation bit: another group of the same value follows
_SIGN = 0x10  # in a value's last group: the value is negative
# 12 groups hold any run an in-memory mask can have, and their 60 bits stay inside int64.
_MAX_GROUPS = 12
# A value needs k + 1 groups once it leaves [-2**(5k - 1), 2**(5k - 1)), the k-group range.
_GROUP_LIMITS = 2 ** (5 * np.arange(1, _MAX_GROUPS) - 1)

MAX_PIXELS = 2**28
"""The most pixels (H * W, and the most along either side) an RLE may have. 8K video is
3.3e7 pixels; a larger size is a damaged file, and decoding it would exhaust memory."""


def encode(mask: np.ndarray) -> dict[str, Any]:
    """The compressed RLE of a 2-D (H, W) mask; any nonzero pixel is foreground."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise InputError(f"mask must be 2-D (H, W), got shape {mask.shape}")
    fg = mask if mask.dtype == np.bool_ else mask != 0
    runs = np.diff(np.concatenate(([0], _change_points(fg), [fg.size])))
    # COCO's first run is background, so a set first pixel opens with an empty run.
    if fg.size and fg[0, 0]:
        runs = np.concatenate(([0], runs))
    return _rle(mask.shape, runs)


def encode_labels(labels: np.ndarray, ids: Iterable[int]) -> dict[int, dict[str, Any]]:
    """``{id: encode(labels == id)}`` for an integer (H, W) label map, scanning it once."""
    labels = np.asarray(labels)
    if labels.ndim != 2 or labels.dtype.kind not in "iu":
        raise InputError(f"labels must be a 2-D integer array, got {labels.dtype} {labels.shape}")
    height, n_pixels = labels.shape[0], labels.size
    if not n_pixels:
        return {int(label_id): encode(labels == label_id) for label_id in ids}
    # Segments: maximal column-major stretches of one label; a mask's runs are its label's.
    changes = _change_points(labels)
    seg_starts = np.concatenate(([0], changes))  # (S,)
    seg_ends = np.concatenate((changes, [n_pixels]))  # (S,)
    seg_labels = labels[seg_starts % height, seg_starts // height]  # (S,)
    # A stable sort groups each label's segments and keeps them in image order.
    by_label = np.argsort(seg_labels, kind="stable")
    sorted_labels = seg_labels[by_label]
    out = {}
    for label_id in ids:
        if not isinstance(label_id, int | np.integer) or isinstance(label_id, bool):
            raise InputError(f"label ids must be ints, got {label_id!r}")
        lo = np.searchsorted(sorted_labels, label_id, side="left")
        hi = np.searchsorted(sorted_labels, label_id, side="right")
        picked = by_label[lo:hi]
        edges = np.column_stack((seg_starts[picked], seg_ends[picked])).ravel()
        out[int(label_id)] = _rle(labels.shape, _runs_from_edges(edges, n_pixels))
    return out


def decode(rle: Mapping[str, Any]) -> np.ndarray:
    """The bool (H, W) mask of a compressed (str, bytes) or uncompressed (list) RLE."""
    (height, width), runs = _parse(rle)
    values = np.arange(runs.size) % 2 == 1
    # Column-major runs fill the transposed (W, H) array row by row.
    return np.ascontiguousarray(np.repeat(values, runs).reshape(width, height).T)


def area(rle: Mapping[str, Any]) -> int:
    """The number of foreground pixels."""
    _, runs = _parse(rle)
    return int(runs[1::2].sum())


def bbox_xyxy(rle: Mapping[str, Any]) -> tuple[float, float, float, float] | None:
    """(x1, y1, x2, y2) pixel extent of the foreground (x2, y2 one past it); None if empty."""
    (height, _), runs = _parse(rle)
    ends = np.cumsum(runs)
    fg = (np.arange(runs.size) % 2 == 1) & (runs > 0)
    if not fg.any():
        return None
    first = ends[fg] - runs[fg]  # (F,) flat index of each foreground run's first pixel
    last = ends[fg] - 1  # (F,) and of its last pixel
    # A run across a column boundary covers that column's bottom and the next one's top.
    if np.any(first // height != last // height):
        y1, y2 = 0, height
    else:
        y1, y2 = int((first % height).min()), int((last % height).max()) + 1
    return float(first[0] // height), float(y1), float(last[-1] // height + 1), float(y2)


def _rle(shape: tuple[int, ...], runs: np.ndarray) -> dict[str, Any]:
    return {"size": [int(shape[0]), int(shape[1])], "counts": _compress(runs)}


def _change_points(grid: np.ndarray) -> np.ndarray:
    """Sorted (K,) column-major flat indices i > 0 of an (H, W) grid where pixel i != i - 1."""
    height, width = grid.shape
    if not grid.size:
        return np.empty(0, dtype=np.int64)
    # Comparing rows in memory order spares a transposed copy of the whole image.
    rows, cols = np.divmod(np.flatnonzero(grid[1:] != grid[:-1]), width)
    within = cols * height + rows + 1
    across = (np.flatnonzero(grid[-1, :-1] != grid[0, 1:]) + 1) * height  # bottom to next top
    return np.sort(np.concatenate((within, across)))


def _runs_from_edges(edges: np.ndarray, n_pixels: int) -> np.ndarray:
    """(R,) runs from (2F,) interleaved foreground start/end flat indices."""
    runs = np.diff(np.concatenate(([0], edges, [n_pixels])))
    # pycocotools ends on the last real run: drop the empty background after a set last pixel.
    return runs[:-1] if runs.size > 1 and runs[-1] == 0 else runs


def _compress(runs: np.ndarray) -> str:
    """pycocotools' counts string of (R,) int runs."""
    values = runs.astype(np.int64)
    values[3:] -= runs[1:-2]
    # A value needs a group per 5 bits of its magnitude (~v for negatives) plus the sign.
    magnitude = np.where(values < 0, ~values, values)
    n_groups = np.searchsorted(_GROUP_LIMITS, magnitude, side="right") + 1  # (R,)
    first_char = np.cumsum(n_groups) - n_groups
    group = np.arange(n_groups.sum()) - np.repeat(first_char, n_groups)  # (C,) 0 = lowest
    owner = np.repeat(values, n_groups)  # (C,) the value each char belongs to
    chars = (owner >> (5 * group)) & 0x1F  # arithmetic shift keeps the two's complement
    chars[group < np.repeat(n_groups - 1, n_groups)] |= _MORE
    return (chars + _OFFSET).astype(np.uint8).tobytes().decode("ascii")


def _decompress(counts: bytes) -> np.ndarray:
    """(R,) int64 runs of a counts string (not yet checked against the size)."""
    codes = np.frombuffer(counts, dtype=np.uint8).astype(np.int64) - _OFFSET
    outside = (codes < 0) | (codes > 0x3F)
    if outside.any():
        bad = chr(counts[int(np.flatnonzero(outside)[0])])
        raise InputError(f"RLE counts has a character outside '0'..'o': {bad!r}")
    if codes.size and codes[-1] & _MORE:
        raise InputError("RLE counts ends inside a value (last character has bit 0x20 set)")
    last_group = np.flatnonzero((codes & _MORE) == 0)  # (R,) index of each value's last char
    first_group = np.concatenate(([0], last_group + 1))[:-1]
    n_groups = last_group - first_group + 1
    if n_groups.size and n_groups.max() > _MAX_GROUPS:
        raise InputError(f"RLE counts has a value longer than {_MAX_GROUPS} characters")
    group = np.arange(codes.size) - np.repeat(first_group, n_groups)
    parts = (codes & 0x1F) << (5 * group)
    values = np.add.reduceat(parts, first_group) if codes.size else parts
    negative = (codes[last_group] & _SIGN) != 0
    values[negative] -= np.int64(1) << (5 * n_groups[negative])
    # Undo the deltas: runs 1, 3, 5, ... and runs 2, 4, 6, ... are each a running sum.
    values[1::2] = np.cumsum(values[1::2])
    values[2::2] = np.cumsum(values[2::2])
    return values


def runs(rle: Mapping[str, Any]) -> tuple[tuple[int, int], np.ndarray]:
    """The (H, W) and the validated (R,) int64 run lengths of an RLE: background first,
    then alternating, over the column-major flattening."""
    return _parse(rle)


def _parse(rle: Mapping[str, Any]) -> tuple[tuple[int, int], np.ndarray]:
    """The checked (H, W) and (R,) int64 runs of an RLE."""
    if not isinstance(rle, Mapping) or "size" not in rle or "counts" not in rle:
        raise InputError("RLE must be a mapping with keys 'size' and 'counts'")
    size, counts = rle["size"], rle["counts"]
    if (
        not isinstance(size, list | tuple)
        or len(size) != 2
        or not all(isinstance(s, int | np.integer) and not isinstance(s, bool) for s in size)
        or min(size) < 0
    ):
        raise InputError(f"RLE size must be two non-negative ints [H, W], got {shown(size)}")
    height, width = int(size[0]), int(size[1])
    # The sides too: an empty [0, 10**30] mask still could not be reshaped.
    if max(height, width) > MAX_PIXELS or height * width > MAX_PIXELS:
        raise InputError(f"RLE size {shown(size)} is over the {MAX_PIXELS}-pixel limit")
    if isinstance(counts, str):
        try:
            counts = counts.encode("ascii")
        except UnicodeEncodeError:
            raise InputError("RLE counts has a non-ASCII character") from None
    if isinstance(counts, bytes):
        runs = _decompress(counts)
    elif isinstance(counts, list | tuple):
        runs = _uncompressed(counts)
    else:
        raise InputError(f"RLE counts must be str, bytes or a list of ints, not {type(counts)}")
    n_pixels = height * width
    if runs.size and runs.min() < 0:
        raise InputError(f"RLE has a negative run: {int(runs.min())}")
    # Bounding each run first keeps the int64 sum from wrapping round to a valid total.
    if runs.size and runs.max() > n_pixels:
        raise InputError(f"RLE has a run of {int(runs.max())} in a {height}x{width} mask")
    total = int(runs.sum())
    if total != n_pixels:
        raise InputError(f"RLE runs sum to {total}, a {height}x{width} mask has {n_pixels}")
    return (height, width), runs


def _uncompressed(counts: list[Any] | tuple[Any, ...]) -> np.ndarray:
    """(R,) int64 runs of a list of ints (not yet checked against the size)."""
    if not all(isinstance(c, int | np.integer) and not isinstance(c, bool) for c in counts):
        raise InputError("RLE counts list must hold only ints")
    try:
        return np.asarray(counts, dtype=np.int64)
    except OverflowError:
        raise InputError("RLE counts list has a run too large for int64") from None
