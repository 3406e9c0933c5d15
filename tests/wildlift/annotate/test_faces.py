"""Semantic face labels: completion, handedness, transfer through box axes, nearest keyframe."""

from __future__ import annotations

from itertools import product

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from wildlift.annotate.faces import (
    AXES,
    auto_labels,
    complete_labels,
    nearest_keyframe,
    transfer_labels,
    transfer_labels_many,
)
from wildlift.errors import InputError
from wildlift.geometry import FACES, axis_angle_to_matrix, quat_to_matrix

PROPERTY = settings(max_examples=50, deadline=None)

VECTOR = {a: np.eye(3)["xyz".index(a[1])] * (1 if a[0] == "+" else -1) for a in AXES}
VALID = []
for _f, _t, _l in product(AXES, repeat=3):
    try:
        VALID.append(complete_labels(_f, _t, _l))
    except InputError:
        pass

rotations = hnp.arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(
    lambda q: np.linalg.norm(q) > 0.1
).map(quat_to_matrix)
labellings = st.sampled_from(VALID)


def test_exactly_the_24_right_handed_triples_are_accepted():
    assert len(VALID) == 24
    for labels in VALID:
        assert list(labels) == list(FACES)
        front, top, left = (VECTOR[labels[k]] for k in ("front", "top", "left"))
        assert np.array_equal(np.cross(top, front), left)
        for name, opposite in (("front", "back"), ("top", "bottom"), ("left", "right")):
            assert np.array_equal(VECTOR[labels[opposite]], -VECTOR[labels[name]])
    assert auto_labels() == dict(zip(FACES, ["+x", "-x", "+y", "-y", "+z", "-z"], strict=True))


@pytest.mark.parametrize("front, top, left, match", [
    ("+x", "+z", "-y", "mirrored: left must be top x front = \\+y"),
    ("+x", "-x", "+y", "perpendicular"),
    ("+x", "+x", "+y", "perpendicular"),
    ("x", "+z", "+y", "not one of"),
])
def test_bad_triples_are_refused_in_one_line(front, top, left, match):
    with pytest.raises(InputError, match=match):
        complete_labels(front, top, left)


@given(labels=labellings)
@PROPERTY
def test_inference_of_the_opposite_faces_is_an_involution(labels):
    # Taking the inferred opposites as primaries infers the original faces back. Swapping
    # two pairs is a rotation (heading flip: front/back and left/right; upside down:
    # top/bottom and left/right); swapping all three is a mirror and is refused.
    for swapped in (("front", "left"), ("top", "left"), ("front", "top")):
        primary = {"front": "back", "top": "bottom", "left": "right"}
        given_labels = {k: labels[primary[k] if k in swapped else k] for k in primary}
        again = complete_labels(**given_labels)
        for k in swapped:
            assert again[primary[k]] == labels[k]
        assert complete_labels(**{k: again[k] for k in primary}) == again
    with pytest.raises(InputError, match="mirrored"):
        complete_labels(labels["back"], labels["bottom"], labels["right"])


# Matrices whose rows are signed unit axes; determinant 1 keeps the 24 rotations.
AXIS_ROTATIONS = [
    m for m in (np.array(rows) for rows in product(list(VECTOR.values()), repeat=3))
    if np.isclose(np.linalg.det(m), 1)
]


@given(labels=labellings, rotation_from=rotations, shuffle=st.sampled_from(AXIS_ROTATIONS),
       wobble=hnp.arrays(np.float64, 3, elements=st.floats(-1, 1)).filter(
           lambda a: np.linalg.norm(a) > 0.1), angle=st.floats(-0.5, 0.5))
@PROPERTY
def test_labels_transfer_through_world_directions_when_pca_permutes_and_flips_axes(
        labels, rotation_from, shuffle, wobble, angle):
    # The other frame's box: the same animal, its axes permuted and flipped by PCA, and
    # the animal turned by up to ~30 degrees.
    rotation_to = axis_angle_to_matrix(wobble, angle) @ rotation_from @ shuffle.T
    moved = transfer_labels(labels, rotation_from, rotation_to)
    assert moved in VALID
    for name in FACES:
        before = rotation_from @ VECTOR[labels[name]]
        after = rotation_to @ VECTOR[moved[name]]
        assert before @ after >= np.cos(np.radians(30)) - 1e-9
    # Without the turn the world directions are recovered exactly, and the map inverts.
    exact = transfer_labels(labels, rotation_from, rotation_from @ shuffle.T)
    for name in FACES:
        assert np.allclose(rotation_from @ VECTOR[labels[name]],
                           rotation_from @ shuffle.T @ VECTOR[exact[name]])
    assert transfer_labels(exact, rotation_from @ shuffle.T, rotation_from) == labels


@given(labels=labellings, rotation_from=rotations,
       targets=st.lists(rotations, min_size=1, max_size=6))
@PROPERTY
def test_transfer_to_many_boxes_is_the_transfer_to_each(labels, rotation_from, targets):
    many = transfer_labels_many(labels, rotation_from, np.stack(targets))
    assert many == [transfer_labels(labels, rotation_from, r) for r in targets]


def test_transfer_checks_its_labels():
    with pytest.raises(InputError, match="lack left"):
        transfer_labels({"front": "+x", "top": "+z"}, np.eye(3), np.eye(3))
    with pytest.raises(InputError, match="inconsistent: back=\\+x"):
        transfer_labels({**auto_labels(), "back": "+x"}, np.eye(3), np.eye(3))
    with pytest.raises(InputError, match="rotation"):
        transfer_labels(auto_labels(), np.eye(3), -np.eye(3))
    assert transfer_labels({"front": "+x", "top": "+z", "left": "+y"}, np.eye(3),
                           np.eye(3)) == auto_labels()


def test_nearest_keyframe_takes_the_earlier_on_ties():
    keys = np.array([10, 20, 40])
    frames = np.array([0, 10, 14, 15, 16, 20, 29, 30, 31, 40, 99])
    assert nearest_keyframe(frames, keys).tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2]
    assert nearest_keyframe(frames, [7]).tolist() == [0] * len(frames)
    with pytest.raises(InputError, match="increasing"):
        nearest_keyframe(frames, [20, 10])
    with pytest.raises(InputError, match="at least one"):
        nearest_keyframe(frames, [])
