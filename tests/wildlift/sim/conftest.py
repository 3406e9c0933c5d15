from __future__ import annotations

import pytest
from support.sim import Rendered, render_frames

from wildlift.sim import build_scene


@pytest.fixture(scope="session")
def mixed_frames() -> Rendered:
    """A few frames of the seven-animal scene at a small size, with their ground truth."""
    scene = build_scene("mixed", 0, size=(240, 136))
    return render_frames(scene, [0, 40, 90, 150, 199])


@pytest.fixture(scope="session")
def elephant_frames() -> Rendered:
    """Low-altitude frames: horizon, sky and overlapping animals."""
    scene = build_scene("elephant-group", 0, size=(240, 136))
    return render_frames(scene, [0, 75, 149])
