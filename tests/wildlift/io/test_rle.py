"""The COCO mask RLE codec agrees with pycocotools byte for byte and rejects bad input."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from pycocotools import mask as coco

from wildlift.errors import InputError
from wildlift.io import rle

PROPERTY = settings(max_examples=200, deadline=None)

# Small grids, empty ones included (pycocotools encodes them as "0"), plus long thin strips.
SHAPES = st.one_of(
    hnp.array_shapes(min_dims=2, max_dims=2, min_side=0, max_side=12),
    st.tuples(st.just(1), st.integers(0, 64)),
    st.tuples(st.integers(0, 64), st.just(1)),
)
MASKS = SHAPES.flatmap(lambda shape: hnp.arrays(np.bool_, shape))
LABELS = SHAPES.flatmap(lambda shape: hnp.arrays(np.int16, shape, elements=st.integers(-2, 3)))


def reference(mask: np.ndarray) -> dict:
    """pycocotools' RLE of a bool (H, W) mask."""
    return coco.encode(np.asfortranarray(mask.astype(np.uint8)))


def column_major_runs(mask: np.ndarray) -> list[int]:
    """COCO's uncompressed counts, counted pixel by pixel: background first."""
    flat = mask.ravel(order="F").tolist()
    runs = [len(list(group)) for _, group in itertools.groupby(flat)]
    return [0, *runs] if flat and flat[0] else runs or [0]


def assert_matches_reference(mask: np.ndarray) -> None:
    ours, theirs = rle.encode(mask), reference(mask)
    assert ours == {"size": theirs["size"], "counts": theirs["counts"].decode()}


@PROPERTY
@given(MASKS)
def test_codec_agrees_with_pycocotools(mask):
    assert_matches_reference(mask)
    for encoded in (rle.encode(mask), reference(mask)):
        decoded = rle.decode(encoded)
        assert decoded.dtype == np.bool_
        np.testing.assert_array_equal(decoded, mask)
    height, width = mask.shape
    uncompressed = {"size": [height, width], "counts": column_major_runs(mask)}
    np.testing.assert_array_equal(rle.decode(uncompressed), mask)
    compressed = coco.frPyObjects(uncompressed, height, width)
    assert rle.encode(mask)["counts"] == compressed["counts"].decode()


@PROPERTY
@given(MASKS)
def test_area_and_bbox_match_the_pixels(mask):
    encoded = rle.encode(mask)
    assert rle.area(encoded) == mask.sum() == coco.area(reference(mask))
    ys, xs = np.nonzero(mask)
    expected = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1) if xs.size else None
    box = rle.bbox_xyxy(encoded)
    assert box == expected
    assert box is None or all(type(v) is float for v in box)


@PROPERTY
@given(LABELS, st.lists(st.integers(-3, 5), max_size=6))
def test_encode_labels_equals_encoding_each_id(labels, ids):
    assert rle.encode_labels(labels, ids) == {i: rle.encode(labels == i) for i in ids}


def test_encode_labels_on_a_label_map():
    labels = np.zeros((288, 512), np.int32)
    labels[10:100, 20:200] = 1
    labels[50:60, 150:400] = 2  # overlaps and splits 1
    labels[280:, 500:] = 3  # touches the last pixel
    encoded = rle.encode_labels(labels, [1, 2, 3, 4])
    for label_id, got in encoded.items():
        assert_matches_reference(labels == label_id)
        np.testing.assert_array_equal(rle.decode(got), labels == label_id)


@pytest.mark.parametrize(
    "mask",
    [
        np.zeros((4, 5), bool),
        np.ones((4, 5), bool),
        np.eye(1, 20, 0, dtype=bool).reshape(4, 5),  # first pixel
        np.eye(1, 20, 19, dtype=bool).reshape(4, 5),  # last pixel
        np.ones((300, 300), bool),  # one run of 90000 > 2**16: a multi-char value
        np.pad(np.ones((290, 300), bool), ((5, 5), (0, 0))),  # long runs and big deltas
    ],
    ids=["empty", "full", "first", "last", "long-run", "long-deltas"],
)
def test_edge_masks(mask):
    assert_matches_reference(mask)
    np.testing.assert_array_equal(rle.decode(rle.encode(mask)), mask)


def test_nonzero_uint8_is_foreground():
    mask = np.arange(12, dtype=np.uint8).reshape(3, 4) % 3 == 0
    assert rle.encode(mask.astype(np.uint8) * 255) == rle.encode(mask)


def test_counts_as_bytes_or_str_decode_alike():
    mask = np.array([[0, 1, 1], [1, 0, 0]], bool)
    counts = rle.encode(mask)["counts"]
    for given_counts in (counts, counts.encode()):
        np.testing.assert_array_equal(rle.decode({"size": (2, 3), "counts": given_counts}), mask)


def test_decode_returns_a_c_ordered_mask():
    assert rle.decode(rle.encode(np.ones((3, 4), bool))).flags.c_contiguous


@pytest.mark.parametrize(
    "bad",
    [
        {"size": [2, 2], "counts": [1, 2]},  # sums to 3, not 4
        {"size": [2, 2], "counts": "12"},
        {"size": [2, 2], "counts": [1, 5]},  # a run longer than the mask
        {"size": [2, 2], "counts": [2, -1, 3]},
        {"size": [2, 2], "counts": "1N"},  # decodes to runs 1, -2
        {"size": [2, 2], "counts": "1 3"},
        {"size": [2, 2], "counts": "1~"},
        {"size": [2, 2], "counts": "4é"},
        {"size": [2, 2], "counts": "4P"},  # last character asks for another
        {"size": [2, 2], "counts": "o" * 12 + "0"},  # a value of 13 characters
        {"size": [2, 2], "counts": [1.0, 3.0]},
        {"size": [2, 2], "counts": [True, 3]},
        {"size": [2, 2], "counts": 4},
        {"size": [2, 2], "counts": None},
        {"size": [2, 2]},
        {"counts": "4"},
        "4",
        None,
        {"size": "2x2", "counts": "4"},
        {"size": [4], "counts": "4"},
        {"size": [1, 2, 2], "counts": "4"},
        {"size": [2.0, 2], "counts": "4"},
        {"size": [True, 4], "counts": "4"},
        {"size": [-2, -2], "counts": "4"},
        {"size": None, "counts": "4"},
    ],
)
@pytest.mark.parametrize("reader", [rle.decode, rle.area, rle.bbox_xyxy])
def test_malformed_rle_raises_input_error(reader, bad):
    with pytest.raises(InputError):
        reader(bad)


@pytest.mark.parametrize(
    ("encoder", "array"),
    [
        (rle.encode, np.zeros((2, 2, 2), bool)),
        (rle.encode, np.zeros(4, bool)),
        (lambda a: rle.encode_labels(a, [1]), np.zeros((2, 2), np.float32)),
        (lambda a: rle.encode_labels(a, [1]), np.zeros(4, np.int32)),
        (lambda a: rle.encode_labels(a, [1.5]), np.zeros((2, 2), np.int32)),
    ],
)
def test_encoders_reject_what_is_not_a_2d_mask_or_label_map(encoder, array):
    with pytest.raises(InputError):
        encoder(array)
