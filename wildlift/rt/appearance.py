"""A cheap appearance descriptor of a detection: the colour of its mask.

The stitching (`wildlift.rt.stitch`) compares a track's last detections with another's
first; two animals of one species, one size and one place differ there only in how they
look. The descriptor is the log-chromaticity of the mean colour inside the mask,
``(log R/G, log B/G)``: a change in the light's brightness (shade, the animal turning
to the sun) scales the three channels together and cancels; the coat's tint does not.
It cannot tell apart two animals of one colour, and a change in the light's colour
(dusk) moves every animal alike, which the stitching's scale of change absorbs.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

from wildlift.errors import InputError
from wildlift.rt.lift import mask_crop

MIN_PIXELS = 20
"""Masks smaller than this give no descriptor: a few pixels' mean is the codec's noise."""
ERODE = 1
"""Pixels taken off the mask's edge, where it bleeds onto the ground (unless that leaves
fewer than `MIN_PIXELS`)."""


def colour_descriptor(rgb: np.ndarray, mask: np.ndarray | Mapping) -> np.ndarray | None:
    """``(2,)`` log-chromaticity of the mean colour of ``rgb (H, W, 3)`` (uint8, RGB)
    inside ``mask`` (bool (H, W) or COCO RLE); None for a mask under `MIN_PIXELS`."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError(f"rgb must be (H, W, 3), got {rgb.shape}")
    crop = mask_crop(mask)
    if crop is None:
        return None
    (y0, y1, x0, x1), inside = crop
    if y1 > rgb.shape[0] or x1 > rgb.shape[1]:
        raise InputError(f"mask reaches ({y1}, {x1}) beyond the image {rgb.shape[:2]}")
    core = cv2.erode(inside.astype(np.uint8), np.ones((2 * ERODE + 1,) * 2, np.uint8),
                     borderValue=0).astype(bool)
    pixels = rgb[y0:y1, x0:x1][core if core.sum() >= MIN_PIXELS else inside]
    if len(pixels) < MIN_PIXELS:
        return None
    # +1 keeps a black channel finite; the mean before the log keeps a striped coat's
    # dark pixels, whose ratios are mostly noise, from dominating.
    mean = pixels.astype(np.float64).mean(axis=0) + 1.0
    return np.log(mean[[0, 2]] / mean[1])
