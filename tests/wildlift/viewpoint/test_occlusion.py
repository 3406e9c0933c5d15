"""Face occlusion by ray casting: hand-made scenes, a brute-force slab reference, trimesh."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from trimesh.ray.ray_triangle import ray_triangle_id

from wildlift.errors import InputError
from wildlift.geometry import OrientedBoxes
from wildlift.viewpoint.occlusion import (
    EPS,
    FaceOcclusion,
    face_occlusion,
    facing,
    ray_box_entry,
)

PROPERTY = settings(max_examples=60, deadline=None)
FRONT, BACK, LEFT, RIGHT, TOP, BOTTOM = range(6)
IDENTITY = [1.0, 0.0, 0.0, 0.0]


def axis_boxes(centers, dims) -> OrientedBoxes:
    """Axis-aligned boxes from lists of centres and (l, w, h)."""
    centers = np.asarray(centers, float)
    return OrientedBoxes(centers, np.asarray(dims, float), np.tile(IDENTITY, (len(centers), 1)))


def only(count: int, box: int, face: int) -> np.ndarray:
    """A test mask selecting one face of one box."""
    test = np.zeros((count, 6), bool)
    test[box, face] = True
    return test


def random_boxes(rng: np.random.Generator, count: int, spread: float) -> OrientedBoxes:
    """count boxes, centres within +-spread, sides 0.3-3 m, uniformly random orientations."""
    quat = rng.normal(size=(count, 4))
    return OrientedBoxes(
        rng.uniform(-spread, spread, (count, 3)), rng.uniform(0.3, 3, (count, 3)), quat
    )


def random_eye(rng: np.random.Generator, distance: tuple[float, float]) -> np.ndarray:
    direction = rng.normal(size=3)
    return direction / np.linalg.norm(direction) * rng.uniform(*distance)


# A 2 m cube at the origin; its front face (x = +1) is seen from the eye at x = 10.
CUBE = ([0.0, 0.0, 0.0], [2.0, 2.0, 2.0])
EYE = np.array([10.0, 0.0, 0.0])


def scene(*others) -> OrientedBoxes:
    """The cube (index 0) and other axis-aligned boxes given as (centre, dims)."""
    boxes = [CUBE, *others]
    return axis_boxes([c for c, _ in boxes], [d for _, d in boxes])


# --- hand-made scenes -------------------------------------------------------------------


def test_box_between_eye_and_face_hides_all_of_it():
    boxes = scene(([5.0, 0.0, 0.0], [1.0, 4.0, 4.0]))
    result = face_occlusion(EYE, boxes, test=only(2, 0, FRONT))
    assert isinstance(result, FaceOcclusion)
    assert result.pct[0, FRONT] == 100.0
    assert result.occluder[0, FRONT] == 1
    assert result.blocked[0, FRONT].all()
    assert result.blocked.shape == (2, 6, 64)


def test_box_behind_the_face_hides_nothing():
    boxes = scene(([-5.0, 0.0, 0.0], [1.0, 4.0, 4.0]))
    result = face_occlusion(EYE, boxes, test=only(2, 0, FRONT))
    assert result.pct[0, FRONT] == 0.0
    assert result.occluder[0, FRONT] == -1
    assert not result.blocked.any()


@pytest.mark.parametrize(("edge", "pct"), [(-0.5, 75.0), (0.0, 50.0), (0.5, 25.0)])
def test_an_edge_on_a_grid_line_hides_whole_columns(edge, pct):
    # The occluder covers y > edge; the eye sits at y = edge, so the edge's plane holds the
    # eye and projects onto the face's line y = edge, a boundary between the 8 x 8 cells.
    eye = np.array([10.0, edge, 0.0])
    boxes = scene(([5.0, edge + 2.0, 0.0], [1.0, 4.0, 6.0]))
    result = face_occlusion(eye, boxes, test=only(2, 0, FRONT))
    assert result.pct[0, FRONT] == pct
    samples = boxes.face_grid(8)[0, FRONT]
    np.testing.assert_array_equal(result.blocked[0, FRONT], samples[:, 1] > edge)


def test_touching_boxes_do_not_hide_each_other():
    # Side by side, sharing the plane x = 1: seen from above (and from above and aside)
    # neither top face is hidden, though they meet along an edge.
    boxes = scene(([2.0, 0.0, 0.0], [2.0, 2.0, 2.0]))
    for eye in ([0.0, 0.0, 10.0], [10.0, 3.0, 10.0], [-10.0, -3.0, 10.0]):
        result = face_occlusion(np.array(eye), boxes)
        assert result.pct[0, TOP] == 0.0 and result.pct[1, TOP] == 0.0
        assert (result.occluder[:, TOP] == -1).all()


def test_flush_faces_lying_in_another_box_surface_are_not_hidden():
    # Overlapping boxes with flush tops: half of each top face's samples lie on the other's
    # top surface, reached from outside at t = 1 exactly; EPS keeps them visible.
    boxes = scene(([1.0, 0.0, 0.0], [2.0, 2.0, 2.0]))
    result = face_occlusion(np.array([0.3, 0.2, 10.0]), boxes)
    assert result.pct[0, TOP] == 0.0 and result.pct[1, TOP] == 0.0


def rotated_pair(rng: np.random.Generator, shift) -> tuple[OrientedBoxes, np.ndarray]:
    """Two 2 m cubes sharing a random rotation R, the second moved by R @ shift, and R."""
    quat = rng.normal(size=4)
    first = OrientedBoxes(rng.uniform(-5, 5, (1, 3)), [[2.0, 2.0, 2.0]], [quat])
    rotation = first.rotation[0]
    center = np.r_[first.center, first.center + rotation @ np.asarray(shift, float)]
    return OrientedBoxes(center, [[2.0, 2.0, 2.0]] * 2, [quat, quat]), rotation


def test_flush_faces_stay_visible_through_rounding():
    # Rotated, the flush samples land a few ulps either side of the other box's surface:
    # EPS, not luck, keeps them visible.
    rng = np.random.default_rng(3)
    for _ in range(20):
        boxes, rotation = rotated_pair(rng, [1.0, 0.0, 0.0])
        eye = boxes.center[0] + rotation @ [0.3, 0.2, 10.0]  # above both, in their frame
        result = face_occlusion(eye, boxes)
        assert result.pct[0, TOP] == 0.0 and result.pct[1, TOP] == 0.0


def test_an_eye_on_another_box_surface_is_not_inside_it():
    # The eye on the second cube's top face, the first cube beside it and higher: the
    # segments to its faces leave the second cube at t = 0 (give or take rounding), which
    # hides nothing.
    rng = np.random.default_rng(4)
    for _ in range(20):
        boxes, rotation = rotated_pair(rng, [0.0, 6.0, -3.0])
        eye = boxes.center[1] + rotation @ [0.1, -0.2, 1.0]
        result = face_occlusion(eye, boxes)
        assert result.pct[0, LEFT] == 0.0  # tested: it faces the eye
        assert np.nansum(result.pct[0]) == 0.0


def test_a_face_glued_under_another_box_is_hidden():
    boxes = scene(([0.0, 0.0, 2.0], [2.0, 2.0, 2.0]))  # stacked on the cube's top face
    result = face_occlusion(np.array([0.5, 0.0, 10.0]), boxes, test=only(2, 0, TOP))
    assert result.pct[0, TOP] == 100.0
    assert result.occluder[0, TOP] == 1


def test_an_eye_inside_another_box_sees_nothing_outside_it():
    boxes = scene(([10.0, 0.0, 0.0], [2.0, 2.0, 2.0]))
    result = face_occlusion(EYE, boxes)
    assert result.pct[0, FRONT] == 100.0
    assert result.occluder[0, FRONT] == 1
    # The eye's own box faces nothing (the eye is behind every face's plane).
    assert np.isnan(result.pct[1]).all()


def test_a_box_never_hides_itself():
    # The eye inside the cube: with every face tested, rays cross the cube, not another box.
    result = face_occlusion(np.zeros(3), scene(), test=np.ones((1, 6), bool))
    np.testing.assert_array_equal(result.pct, np.zeros((1, 6)))
    boxes = scene(([0.0, 0.0, 8.0], [1.0, 1.0, 1.0]))
    result = face_occlusion(EYE, boxes, test=np.ones((2, 6), bool))
    # Rays to the back face run through the cube itself, which does not count.
    assert result.pct[0, BACK] == 0.0


def test_one_box_and_no_boxes():
    result = face_occlusion(EYE, scene())
    expected = np.full((1, 6), np.nan)
    expected[0, FRONT] = 0.0  # the only face whose normal points to the eye
    np.testing.assert_array_equal(result.pct, expected)
    np.testing.assert_array_equal(result.occluder, -np.ones((1, 6)))
    assert not result.blocked.any()
    empty = axis_boxes(np.zeros((0, 3)), np.zeros((0, 3)))
    result = face_occlusion(EYE, empty, n=4)
    assert result.pct.shape == (0, 6) and result.occluder.shape == (0, 6)
    assert result.blocked.shape == (0, 6, 16)


def test_faces_turned_away_are_not_tested():
    boxes = scene(([5.0, 0.0, 0.0], [1.0, 4.0, 4.0]))
    eye = np.array([10.0, 4.0, 6.0])  # sees front, left and top of the cube
    result = face_occlusion(eye, boxes)
    seen = np.zeros((2, 6), bool)
    seen[:, [FRONT, LEFT, TOP]] = True
    np.testing.assert_array_equal(~np.isnan(result.pct), seen)
    assert (result.occluder[~seen] == -1).all()
    assert not result.blocked[~seen].any()
    assert result.pct[0, FRONT] > 0  # the slab in front still hides part of it


def test_the_occluder_blocks_most_samples_and_ties_go_to_the_lower_index():
    half = ([5.0, 2.0, 0.0], [1.0, 4.0, 6.0])  # hides y > 0: 32 samples
    whole = ([7.0, 0.0, 0.0], [1.0, 6.0, 6.0])  # hides all 64
    result = face_occlusion(EYE, scene(half, whole), test=only(3, 0, FRONT))
    assert result.pct[0, FRONT] == 100.0 and result.occluder[0, FRONT] == 2
    other_half = ([5.0, -2.0, 0.0], [1.0, 4.0, 6.0])  # hides y < 0: 32 samples, a tie
    result = face_occlusion(EYE, scene(other_half, half), test=only(3, 0, FRONT))
    assert result.pct[0, FRONT] == 100.0 and result.occluder[0, FRONT] == 1


def test_inputs_are_validated():
    boxes = scene()
    bad_calls = [
        lambda: face_occlusion(np.zeros(2), boxes),
        lambda: face_occlusion(np.array([np.nan, 0, 0]), boxes),
        lambda: face_occlusion(EYE, boxes, test=np.ones((2, 6), bool)),
        lambda: face_occlusion(EYE, boxes, test=np.ones((1, 6), int)),
        lambda: face_occlusion(EYE, boxes, n=0),
        lambda: face_occlusion(EYE, boxes, n=2.5),
        lambda: face_occlusion(EYE, boxes, n=True),
        lambda: face_occlusion(EYE, [CUBE]),
        lambda: ray_box_entry(np.zeros((2, 3)), np.zeros((3, 3)), boxes),
        lambda: ray_box_entry(np.zeros((2, 2)), np.zeros((2, 2)), boxes),
        lambda: facing(np.zeros(4), boxes),
    ]
    for call in bad_calls:
        with pytest.raises(InputError) as info:
            call()
        assert "\n" not in str(info.value)
    assert face_occlusion(EYE, boxes, n=np.int64(3)).blocked.shape == (1, 6, 9)


@pytest.mark.filterwarnings("error")
def test_ray_box_entry_by_hand_including_parallel_rays():
    box = scene()
    origins = np.array(
        [
            [-5.0, 0.0, 0.0],  # through the centre: both y and z deltas are 0 at u = 0
            [-5.0, 3.0, 0.0],  # parallel to the y slab, outside it
            [-5.0, 1.0, 1.0],  # parallel, along an edge of the surface: inside (closed)
            [-5.0, 0.5, 0.0],
            [0.5, 0.5, 0.5],  # a point segment inside
            [3.0, 0.0, 0.0],  # a point segment outside
            [0.0, 0.0, 0.0],  # from the centre outwards
        ]
    )
    targets = np.array(
        [
            [5.0, 0.0, 0.0],
            [5.0, 3.0, 0.0],
            [5.0, 1.0, 1.0],
            [5.0, 0.5, 10.0],
            [0.5, 0.5, 0.5],
            [3.0, 0.0, 0.0],
            [0.0, 0.0, 4.0],
        ]
    )
    t_enter, t_exit = ray_box_entry(origins, targets, box)
    assert t_enter.shape == t_exit.shape == (7, 1)
    expected = np.array(
        [
            [0.4, 0.6],
            [np.inf, -np.inf],
            [0.4, 0.6],
            [0.4, 0.1],
            [-np.inf, np.inf],
            [np.inf, -np.inf],
            [-0.25, 0.25],
        ]
    )
    np.testing.assert_allclose(np.c_[t_enter, t_exit], expected, rtol=0, atol=1e-12)
    assert not np.isnan(t_enter).any() and not np.isnan(t_exit).any()
    # Many boxes, no rays and no boxes.
    assert ray_box_entry(origins, targets, scene(CUBE, CUBE))[0].shape == (7, 3)
    assert ray_box_entry(np.zeros((0, 3)), np.zeros((0, 3)), box)[0].shape == (0, 1)
    none = axis_boxes(np.zeros((0, 3)), np.zeros((0, 3)))
    assert ray_box_entry(origins, targets, none)[1].shape == (7, 0)


@pytest.mark.filterwarnings("error")
def test_parallel_rays_in_face_occlusion_raise_no_warnings():
    # The eye level with the cube's centre and its samples: many eye-to-sample deltas are 0
    # in some unit-frame axis, with the eye exactly on that slab's mid-plane (0 * inf).
    boxes = scene(([5.0, 0.125, 0.125], [1.0, 1.0, 1.0]))
    result = face_occlusion(np.array([10.0, 0.125, 0.125]), boxes, test=only(2, 0, FRONT))
    assert result.blocked[0, FRONT].sum() > 0 and not np.isnan(result.pct[0, FRONT])


# --- ray_box_entry against dense point sampling -------------------------------------------


@st.composite
def boxes_and_segments(draw):
    """3 boxes (centres within 8 m, sides 0.2-6 m, some axis-aligned) and 4 segments, some
    with coordinates shared by both ends (parallel to an axis)."""
    center = draw(hnp.arrays(np.float64, (3, 3), elements=st.floats(-8, 8)))
    dims = draw(hnp.arrays(np.float64, (3, 3), elements=st.floats(0.2, 6)))
    quat = draw(hnp.arrays(np.float64, (3, 4), elements=st.floats(-1, 1)))
    quat[np.linalg.norm(quat, axis=1) < 0.1] = IDENTITY
    aligned = draw(hnp.arrays(np.bool_, 3))
    quat[aligned] = IDENTITY
    origins = draw(hnp.arrays(np.float64, (4, 3), elements=st.floats(-12, 12)))
    targets = draw(hnp.arrays(np.float64, (4, 3), elements=st.floats(-12, 12)))
    shared = draw(hnp.arrays(np.bool_, (4, 3)))
    targets[shared] = origins[shared]
    return OrientedBoxes(center, dims, quat), origins, targets


@settings(max_examples=150, deadline=None)
@given(boxes_and_segments())
def test_ray_box_entry_matches_dense_sampling(case):
    boxes, origins, targets = case
    t_enter, t_exit = ray_box_entry(origins, targets, boxes)
    assert not np.isnan(t_enter).any() and not np.isnan(t_exit).any()
    t = np.linspace(-0.5, 1.5, 801)  # beyond the segment too: the parameters are the line's
    points = (origins[:, None] + t[:, None] * (targets - origins)[:, None]).reshape(-1, 3)
    inside = boxes.contains(points).reshape(len(boxes), len(origins), t.size)  # (M, R, T)
    # How far each point is outside the box (negative inside): points within 1e-7 m of the
    # surface are too close to call, so they are left out.
    depth = (np.abs(boxes.to_local(points)) - 0.5 * boxes.dims[:, None]).max(axis=-1)
    clear = np.abs(depth.reshape(inside.shape)) > 1e-7
    ours = (t_enter.T[..., None] <= t) & (t <= t_exit.T[..., None])
    np.testing.assert_array_equal(ours[clear], inside[clear])
    # Where the line meets a box, its entry and exit points lie on that box's surface.
    hit = np.isfinite(t_enter) & np.isfinite(t_exit) & (t_enter <= t_exit)
    for which in (t_enter, t_exit):
        r, m = np.nonzero(hit)
        ends = origins[r] + which[r, m][:, None] * (targets[r] - origins[r])
        local = np.einsum("nji,nj->ni", boxes.rotation[m], ends - boxes.center[m])
        gap = (np.abs(local) - 0.5 * boxes.dims[m]).max(axis=1)
        np.testing.assert_allclose(gap, 0.0, atol=1e-9)


# --- face_occlusion against the dense rule and against trimesh ---------------------------


def dense_rule(eye: np.ndarray, boxes: OrientedBoxes, n: int) -> np.ndarray:
    """(N, 6, n*n) the occlusion rule evaluated on every (sample, other box), no broad phase."""
    samples = boxes.face_grid(n).reshape(-1, 3)
    t_enter, t_exit = ray_box_entry(np.broadcast_to(eye, samples.shape), samples, boxes)
    hit = np.maximum(t_enter, EPS) < np.minimum(t_exit, 1 - EPS)  # (N * 6 * S, M)
    hit = hit.reshape(len(boxes), -1, len(boxes))
    hit[np.arange(len(boxes)), :, np.arange(len(boxes))] = False
    return hit.any(axis=2).reshape(len(boxes), 6, n * n)


@PROPERTY
@given(st.integers(0, 2**32 - 1), st.integers(2, 8), st.sampled_from([1.5, 4.0]))
def test_face_occlusion_matches_the_rule_on_every_pair(seed, count, spread):
    # Crowded (spread 1.5 m) and looser herds, eyes near and far, all faces tested: the
    # broad phase must never drop a pair that blocks.
    rng = np.random.default_rng(seed)
    boxes = random_boxes(rng, count, spread)
    eye = random_eye(rng, (3.0, 25.0))
    result = face_occlusion(eye, boxes, test=np.ones((count, 6), bool), n=5)
    expected = dense_rule(eye, boxes, 5)
    np.testing.assert_array_equal(result.blocked, expected)
    np.testing.assert_allclose(result.pct, expected.mean(axis=2) * 100, rtol=1e-12)


@PROPERTY
@given(st.integers(0, 2**32 - 1), st.integers(1, 6))
def test_default_faces_are_those_facing_the_eye(seed, count):
    rng = np.random.default_rng(seed)
    boxes = random_boxes(rng, count, 4.0)
    eye = random_eye(rng, (0.0, 20.0))
    toward = np.einsum("nfi,nfi->nf", boxes.face_normals(), eye - boxes.face_centers())
    np.testing.assert_array_equal(facing(eye, boxes), toward > 0)
    result = face_occlusion(eye, boxes, n=2)
    np.testing.assert_array_equal(~np.isnan(result.pct), toward > 0)


class _BoundsTree:
    """The broad-phase index trimesh's ray code queries, in numpy (rtree is not installed):
    `bounds` of all triangles and the triangles whose bounds overlap a query box."""

    def __init__(self, triangles: np.ndarray) -> None:
        self._lo, self._hi = triangles.min(axis=1), triangles.max(axis=1)
        self.bounds = np.r_[self._lo.min(axis=0), self._hi.max(axis=0)]

    def intersection(self, query) -> np.ndarray:
        query = np.asarray(query)
        overlap = (self._lo <= query[3:]) & (self._hi >= query[:3])
        return np.flatnonzero(overlap.all(axis=1))


def box_mesh(boxes: OrientedBoxes, i: int) -> trimesh.Trimesh:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = boxes.rotation[i], boxes.center[i]
    return trimesh.creation.box(extents=boxes.dims[i], transform=pose)


def trimesh_first_hits(mesh: trimesh.Trimesh, eye: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Distance from the eye to the nearest surface hit of each ray eye -> target (inf: none).

    `ray_triangle_id` is what `RayMeshIntersector.intersects_id` runs; it is called directly
    with a numpy stand-in for the mesh's r-tree.
    """
    directions = targets - eye
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    origins = np.broadcast_to(eye, targets.shape)
    _, ray, location = ray_triangle_id(
        mesh.triangles,
        origins,
        directions,
        triangles_normal=mesh.face_normals,
        tree=_BoundsTree(mesh.triangles),
        multiple_hits=True,
    )
    first = np.full(len(targets), np.inf)
    if len(ray):
        np.minimum.at(first, ray, np.linalg.norm(location - eye, axis=1))
    return first


def trimesh_blocked(eye: np.ndarray, boxes: OrientedBoxes, n: int) -> np.ndarray:
    """(N, 6, n*n): a surface of another box is hit before the sample (trimesh)."""
    samples = boxes.face_grid(n)
    out = np.zeros(samples.shape[:3], bool)
    meshes = [box_mesh(boxes, i) for i in range(len(boxes))]
    for i in range(len(boxes)):
        others = trimesh.util.concatenate([m for j, m in enumerate(meshes) if j != i])
        targets = samples[i].reshape(-1, 3)
        first = trimesh_first_hits(others, eye, targets)
        out[i] = (first < np.linalg.norm(targets - eye, axis=1)).reshape(6, n * n)
    return out


def grazing(eye: np.ndarray, boxes: OrientedBoxes, n: int, tol: float = 1e-6) -> np.ndarray:
    """(N, 6, n*n): the segment to the sample touches another box within tol (as a share of
    its length) of not touching it: edges and corners grazed, surfaces met at the sample."""
    samples = boxes.face_grid(n).reshape(-1, 3)
    t_enter, t_exit = ray_box_entry(np.broadcast_to(eye, samples.shape), samples, boxes)
    overlap = np.minimum(t_exit, 1.0) - np.maximum(t_enter, 0.0)  # inside length, or gap
    close = (np.abs(overlap) < tol).reshape(len(boxes), -1, len(boxes))
    close[np.arange(len(boxes)), :, np.arange(len(boxes))] = False
    return close.any(axis=2).reshape(len(boxes), 6, n * n)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 8))
def test_face_occlusion_agrees_with_trimesh(seed, count):
    rng = np.random.default_rng(seed)
    boxes = random_boxes(rng, count, 3.0)
    # Every box lies within 3 sqrt(3) + 3 sqrt(3) / 2 < 8 m of the origin: the eye is outside.
    eye = random_eye(rng, (8.0, 20.0))
    result = face_occlusion(eye, boxes, test=np.ones((count, 6), bool))
    reference = trimesh_blocked(eye, boxes, 8)
    unclear = grazing(eye, boxes, 8)
    assert unclear.mean() < 0.01
    np.testing.assert_array_equal(result.blocked[~unclear], reference[~unclear])


def test_face_occlusion_agrees_with_trimesh_on_a_herd_seen_from_a_drone():
    rng = np.random.default_rng(7)
    count = 7
    yaw = rng.uniform(0, 2 * np.pi, count)
    quat = np.c_[np.cos(yaw / 2), np.zeros((count, 2)), np.sin(yaw / 2)]
    dims = np.tile([2.5, 0.7, 1.4], (count, 1)) * rng.uniform(0.8, 1.2, (count, 1))
    center = np.c_[rng.uniform(-6, 6, (count, 2)), 0.5 * dims[:, 2]]
    boxes = OrientedBoxes(center, dims, quat)
    test = np.ones((count, 6), bool)
    test[:, BOTTOM] = False
    hidden = 0
    for eye in ([30.0, 0.0, 20.0], [0.0, -25.0, 8.0], [18.0, 18.0, 3.0]):
        eye = np.array(eye)
        result = face_occlusion(eye, boxes, test=test)
        reference = trimesh_blocked(eye, boxes, 8) & test[..., None]
        unclear = grazing(eye, boxes, 8)
        np.testing.assert_array_equal(result.blocked[~unclear], reference[~unclear])
        hidden += result.blocked.sum()
    assert hidden > 0  # the low, oblique eye sees animals behind others
