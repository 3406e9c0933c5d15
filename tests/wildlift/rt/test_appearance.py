"""The colour descriptor of a mask: what it sees and what it ignores."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wildlift.errors import InputError
from wildlift.io import rle
from wildlift.rt.appearance import colour_descriptor

GRASS = (70, 110, 40)


def _animal(coat, shape=(40, 60), box=(10, 30, 15, 45)) -> tuple[np.ndarray, np.ndarray]:
    """An image of grass with a rectangle of ``coat`` (RGB 0-255) and its mask."""
    rgb = np.empty((*shape, 3), np.uint8)
    rgb[:] = GRASS
    y0, y1, x0, x1 = box
    rgb[y0:y1, x0:x1] = coat
    mask = np.zeros(shape, bool)
    mask[y0:y1, x0:x1] = True
    return rgb, mask


@settings(max_examples=40, deadline=None)
@given(coat=st.tuples(*[st.integers(120, 200)] * 3), light=st.floats(0.4, 1.25))
def test_the_brightness_of_the_light_cancels(coat, light):
    rgb, mask = _animal(coat)
    dimmer = np.round(rgb.astype(float) * light).astype(np.uint8)
    # The +1 of the log and uint8 rounding leave under 0.02.
    assert np.abs(colour_descriptor(dimmer, mask) - colour_descriptor(rgb, mask)).max() < 0.02


def test_a_tint_of_the_coat_is_seen():
    white = colour_descriptor(*_animal((200, 200, 200)))
    warm = colour_descriptor(*_animal((220, 200, 180)))
    np.testing.assert_allclose(white, [0.0, 0.0], atol=1e-9)
    assert warm[0] > 0.08 and warm[1] < -0.08  # redder, less blue


def test_the_mask_edge_where_it_bleeds_onto_the_ground_is_left_out():
    rgb, mask = _animal((200, 200, 200))
    bled = mask.copy()
    bled[9, 15:45] = bled[30, 15:45] = True  # a row of grass above and below the coat
    np.testing.assert_allclose(colour_descriptor(rgb, bled), [0.0, 0.0], atol=1e-9)


def test_an_rle_and_a_bool_mask_give_the_same():
    rgb, mask = _animal((180, 170, 150))
    np.testing.assert_array_equal(colour_descriptor(rgb, rle.encode(mask)),
                                  colour_descriptor(rgb, mask))


def test_too_few_pixels_give_nothing():
    rgb, mask = _animal((200, 200, 200), box=(10, 13, 10, 15))  # 15 pixels
    assert colour_descriptor(rgb, mask) is None
    assert colour_descriptor(rgb, np.zeros(mask.shape, bool)) is None
    # A thin mask that erosion would empty is described from all of its pixels.
    rgb, mask = _animal((200, 190, 180), box=(10, 12, 10, 30))
    assert colour_descriptor(rgb, mask) is not None


def test_bad_input_is_refused():
    rgb, mask = _animal((200, 200, 200))
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        colour_descriptor(rgb[..., 0], mask)
    with pytest.raises(InputError, match="beyond the image"):
        colour_descriptor(rgb[:20], mask)
