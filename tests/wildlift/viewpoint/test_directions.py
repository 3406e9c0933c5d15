"""Wildbook viewpoint labels, body-frame directions, compass bearings and suggestions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wildlift.errors import InputError
from wildlift.geometry import OrientedBoxes, axis_angle_to_matrix
from wildlift.geometry.gravity import up_world
from wildlift.sim import build_scene
from wildlift.viewpoint.directions import (
    body_directions,
    by_compass,
    compass_bearing,
    on_the_animal,
    suggest,
    wildbook_viewpoint,
)


def test_wildbook_labels_on_the_ring_and_above():
    az = np.array([0, 90, -90, 180, 45, -45, 135, -135, 0, 0, 180, 0, 22.4, 22.6])
    el = np.array([0, 0, 0, 0, 0, 0, 0, 0, 45, 80, -30, -80, 0, 0])
    assert wildbook_viewpoint(az, el).tolist() == [
        "front", "left", "right", "back", "frontleft", "frontright", "backleft", "backright",
        "upfront", "up", "downback", "down", "front", "frontleft"]


def _box(R: np.ndarray, center=(0.0, 0.0, 0.0)) -> OrientedBoxes:
    return OrientedBoxes.from_matrices(np.array([center]), np.array([[2.0, 1.0, 1.0]]),
                                       np.array([R]))


@given(axis=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda a: np.linalg.norm(a) > 0.1),
       angle=st.floats(-3, 3), az=st.floats(-179, 179), el=st.floats(-85, 85))
@settings(max_examples=40, deadline=None)
def test_body_directions_follow_the_animal_not_the_world(axis, angle, az, el):
    R = axis_angle_to_matrix(np.array(axis), angle)
    a, e = np.radians(az), np.radians(el)
    local = 30.0 * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    eye = (R @ local + [5.0, -2.0, 1.0])[None]
    got_az, got_el = body_directions(_box(R, (5.0, -2.0, 1.0)), eye)
    assert got_az[0] == pytest.approx(az, abs=1e-6)
    assert got_el[0] == pytest.approx(el, abs=1e-6)


def test_compass_bearings_on_a_simulated_flight():
    # The simulator's world is east-north-up and its SRT yaw is the camera's compass bearing.
    scene = build_scene("zebra-crossing", 0, frames=20)
    flight = scene.flight
    for f in (0, 10, 19):
        c2w = flight.cam2world[f]
        yaw, pitch, roll = flight.gimbal[f]
        up = up_world(c2w, pitch, roll)
        np.testing.assert_allclose(up, [0, 0, 1], atol=1e-9)
        assert compass_bearing(c2w[:3, 2], c2w, yaw, up) == pytest.approx(yaw % 360, abs=1e-9)
        north = compass_bearing(np.array([0.0, 1, 0]), c2w, yaw, up)
        assert min(north, 360.0 - north) == pytest.approx(0.0, abs=1e-9)
        assert compass_bearing(np.array([1.0, 0, 0]), c2w, yaw, up) == pytest.approx(90.0)
        assert compass_bearing(np.array([0.0, -1, 0]), c2w, yaw, up) == pytest.approx(180.0)


def test_suggestions_point_at_the_face_from_above():
    R = axis_angle_to_matrix(np.array([0.0, 0, 1]), 0.7)
    box = _box(R)
    left = suggest(box, "left", elevation_deg=30.0)
    normal = R[:, 1]
    assert left.direction_world @ normal == pytest.approx(np.cos(np.radians(30)))
    assert left.direction_world[2] == pytest.approx(0.5)
    assert left.azimuth_deg == 90.0 and left.bearing_deg is None
    top = suggest(box, "top")
    np.testing.assert_allclose(top.direction_world, [0, 0, 1], atol=1e-12)
    assert top.azimuth_deg is None
    with pytest.raises(InputError):
        suggest(box, "bottom")
    with pytest.raises(InputError):
        suggest(box, "left", elevation_deg=95)


def test_compass_points_and_sides_read_as_words():
    assert by_compass(337.0, 30.0) == "337° (NNW) from the animal, 30° above the horizon"
    assert by_compass(None, 90.0) == "overhead"
    assert by_compass(None, None).startswith("unknown")
    assert on_the_animal(90.0, 30.0) == "on its left, 30° up (azimuth +90°)"
    assert on_the_animal(180.0, 30.0) == "behind it, 30° up (azimuth 180°)"
    assert on_the_animal(0.0, 30.0) == "in front of it, 30° up (azimuth 0°)"
    assert on_the_animal(-90.0, 30.0) == "on its right, 30° up (azimuth -90°)"
    assert on_the_animal(None, 90.0).startswith("straight above it")
