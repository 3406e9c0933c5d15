"""How the box tool draws: the edge colours and thicknesses (the legend says the same) and
a box's 12 edges in box-local coordinates."""

from __future__ import annotations

import cv2
import numpy as np

FRONT_RGB, TOP_RGB = (255, 140, 0), (30, 120, 255)
FRONT_LIGHT_RGB, TOP_LIGHT_RGB = (255, 200, 140), (150, 190, 255)
AUTO_RGB, EDITED_RGB, INTERPOLATED_RGB = (160, 160, 160), (230, 60, 200), (215, 215, 215)
ACCEPTED_RGB, REJECTED_RGB, FILL_RGB = (40, 200, 80), (220, 30, 30), (200, 200, 200)
HIGHLIGHT_RGB = np.array([255, 235, 60], dtype=np.float32)
THICKNESS = {"full": 5.0, "semantic": 4.0, "none": 2.0}
DASHES = 4
"""Dashes per edge of an interpolated box."""


def axis_of(label: str) -> tuple[int, float]:
    """(axis index, sign) of a face label such as '-y'."""
    return "xyz".index(label[1]), 1.0 if label[0] == "+" else -1.0


def box_edges(dims: np.ndarray, front: str, top: str, dashed: bool
               ) -> tuple[np.ndarray, np.ndarray]:
    """The 12 edges (box-local, (S, 2, 3), split in dashes when ``dashed``) and each
    segment's role: 0 front, 1 top, 2 other."""
    half = np.asarray(dims, dtype=float) / 2
    fa, fs = axis_of(front)
    ta, ts = axis_of(top)
    segments, roles = [], []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        for s1 in (-1.0, 1.0):
            for s2 in (-1.0, 1.0):
                start = np.zeros(3)
                start[others[0]], start[others[1]] = s1, s2
                start[axis] = -1.0
                end = start.copy()
                end[axis] = 1.0
                fixed = {others[0]: s1, others[1]: s2}
                role = 0 if fixed.get(fa) == fs else 1 if fixed.get(ta) == ts else 2
                a, b = start * half, end * half
                if dashed:
                    cuts = np.linspace(0.0, 1.0, 2 * DASHES + 1)
                    for i in range(0, 2 * DASHES, 2):
                        segments.append([a + (b - a) * cuts[i], a + (b - a) * cuts[i + 1]])
                        roles.append(role)
                else:
                    segments.append([a, b])
                    roles.append(role)
    return np.asarray(segments, dtype=np.float32), np.asarray(roles)


def palette(track: int) -> tuple[int, int, int]:
    """A stable, distinct colour per track (golden-angle hues)."""
    hue = (track * 137.508) % 360.0
    hsv = np.uint8([[[hue / 2.0, 170, 230]]])
    r, g, b = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0]
    return int(r), int(g), int(b)
