"""Face visibility and the quality terms: hand-computed cases, extremes, semantic axes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.path import Path as PolygonPath

from wildlift.annotate.faces import AXES, complete_labels
from wildlift.errors import InputError
from wildlift.geometry import OrientedBoxes, axis_angle_to_matrix, intrinsics, quat_to_matrix
from wildlift.viewpoint.visibility import (
    VIEW_FACES,
    QualitySettings,
    face_quality,
    semantic_boxes,
)

W, H = 640, 480


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV cam2world (4, 4) at ``eye`` looking at ``target``."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, (0.0, 1.0, 0.0))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def box(center=(0.0, 0.0, 0.0), dims=(2.0, 1.0, 1.0), R=None) -> OrientedBoxes:
    R = np.eye(3) if R is None else R
    return OrientedBoxes.from_matrices(np.array([center], float), np.array([dims], float),
                                       np.array([R], float))


K = intrinsics(500.0, 500.0, (W - 1) / 2, (H - 1) / 2)


def test_a_camera_in_front_sees_the_front_head_on():
    cam = look_at(np.array([10.0, 0.0, 0.0]), np.zeros(3))
    fq = face_quality(box(), cam, K, W, H)
    assert fq.cos_view[0].tolist() == pytest.approx([1, -1, 0, 0, 0], abs=1e-12)
    assert fq.visible[0].tolist() == [True, False, False, False, False]
    # Head-on and centred: V = 1, D = 1 (the face centre projects to the image centre),
    # R = 1 (a fronto-parallel rectangle keeps its aspect ratio under perspective).
    assert fq.v[0, 0] == pytest.approx(1.0)
    assert fq.d[0, 0] == pytest.approx(1.0)
    assert fq.r[0, 0] == pytest.approx(1.0)
    # The 1 x 1 front face at 9 m: 500 / 9 pixels a side.
    assert fq.area_px[0, 0] == pytest.approx((500.0 / 9.0) ** 2)
    assert fq.a[0, 0] == pytest.approx(min(1.0, (500.0 / 9) ** 2 / (0.02 * W * H)))
    assert fq.q[0, 0] == pytest.approx((1 + fq.a[0, 0] + 1 + 1) / 4)
    assert np.all(fq.q[0, 1:] == 0) and np.all(fq.v[0, 1:] == 0)


def test_the_visibility_threshold_is_on_the_dot_product():
    # The camera 0.05 rad off the front's plane sees the left face at cos ~ 0.05.
    angle = 0.05
    eye = 50.0 * np.array([np.cos(angle), np.sin(angle), 0.0])
    cam = look_at(eye, np.zeros(3))
    left = VIEW_FACES.index("left")
    assert not face_quality(box(), cam, K, W, H).visible[0, left]
    assert face_quality(box(), cam, K, W, H, QualitySettings(visible_threshold=0.0)
                        ).visible[0, left]
    with pytest.raises(InputError, match="visible_threshold"):
        QualitySettings(visible_threshold=1.5)


def test_area_reaches_one_at_the_reference_share_of_the_image():
    cam = look_at(np.array([10.0, 0.0, 0.0]), np.zeros(3))
    side = 500.0 / 9.0
    share = side * side / (W * H)
    exact = face_quality(box(), cam, K, W, H, QualitySettings(area_reference=share))
    half = face_quality(box(), cam, K, W, H, QualitySettings(area_reference=2 * share))
    small = face_quality(box(), cam, K, W, H, QualitySettings(area_reference=share / 3))
    assert exact.a[0, 0] == pytest.approx(1.0)
    assert half.a[0, 0] == pytest.approx(0.5)
    assert small.a[0, 0] == 1.0


def test_centrality_falls_to_zero_at_the_image_corner():
    # Aim the camera so that the box centre projects onto the image's corner pixel.
    cam = look_at(np.array([10.0, 0.0, 0.0]), np.zeros(3))
    corner = np.array([[500.0, 0, 0], [0, 500.0, 0], [0, 0, 1]])  # principal point at (0, 0)
    far = face_quality(box(dims=(0.01, 0.01, 0.01)), cam, corner, W, H)
    # centre (W-1)/2, (H-1)/2 away from pixel (0, 0) of a W x H image: half the diagonal
    # of the pixel-centre grid, slightly less than half the image diagonal.
    expected = 1 - np.hypot((W - 1) / 2, (H - 1) / 2) / (0.5 * np.hypot(W, H))
    assert far.d[0, 0] == pytest.approx(expected, abs=1e-6)
    assert far.d[0, 0] < 0.01


@given(theta=st.floats(0.0, 1.3))
@settings(max_examples=25, deadline=None)
def test_foreshortening_falls_as_the_cosine_of_the_tilt(theta):
    # A far camera (nearly orthographic) turned by theta about the vertical: the front
    # face's width shrinks by cos(theta), its height stays.
    eye = 2000.0 * np.array([np.cos(theta), np.sin(theta), 0.0])
    cam = look_at(eye, np.zeros(3))
    long_lens = intrinsics(1e5, 1e5, (W - 1) / 2, (H - 1) / 2)
    fq = face_quality(box(dims=(2.0, 3.0, 1.5)), cam, long_lens, W, H)
    assert fq.r[0, 0] == pytest.approx(np.cos(theta), abs=2e-3)
    assert fq.v[0, 0] == pytest.approx(np.cos(theta), abs=1e-9) or not fq.visible[0, 0]


def test_a_face_behind_the_camera_has_no_image_terms():
    cam = look_at(np.array([5.0, 0.0, 0.0]), np.array([10.0, 0.0, 0.0]))  # looking away
    fq = face_quality(box(), cam, K, W, H)
    assert np.all(fq.a[0] == 0) and np.all(fq.d[0] == 0) and np.all(fq.r[0] == 0)


def test_area_outside_the_image_is_clipped_like_a_pixel_count():
    rng = np.random.default_rng(5)
    for _ in range(20):
        eye = rng.uniform([-8, -8, 3], [8, 8, 12])
        target = rng.uniform(-2, 2, 3)
        cam = look_at(eye, target)
        R = axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0, np.pi))
        b = box(center=rng.uniform(-1, 1, 3), dims=rng.uniform(0.5, 3, 3), R=R)
        fq = face_quality(b, cam, K, W, H)
        corners = b.face_corners()[0, :5]
        world2cam = np.linalg.inv(cam)
        for f in range(5):
            c = corners[f] @ world2cam[:3, :3].T + world2cam[:3, 3]
            if np.any(c[:, 2] <= 0):
                continue
            uv = c[:, :2] / c[:, 2:] * 500.0 + [(W - 1) / 2, (H - 1) / 2]
            # Count quarter-pixel cells of the image inside the projected face.
            lo = np.clip(np.floor(uv.min(axis=0)), -0.5, [W - 0.5, H - 0.5])
            hi = np.clip(np.ceil(uv.max(axis=0)), -0.5, [W - 0.5, H - 0.5])
            yy, xx = np.mgrid[lo[1]:hi[1]:0.25, lo[0]:hi[0]:0.25] + 0.125
            cells = np.column_stack([xx.ravel(), yy.ravel()])
            count = PolygonPath(uv).contains_points(cells).sum() * 0.0625 if len(cells) else 0
            assert fq.area_px[0, f] == pytest.approx(count, rel=0.02, abs=30.0)


def test_cameras_per_row_and_bad_shapes():
    cams = np.stack([look_at(np.array([10.0, 0, 0]), np.zeros(3)),
                     look_at(np.array([-10.0, 0, 0]), np.zeros(3))])
    two = OrientedBoxes(np.zeros((2, 3)), np.ones((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)))
    fq = face_quality(two, cams, np.stack([K, K]), W, H)
    assert fq.visible[:, :2].tolist() == [[True, False], [False, True]]
    with pytest.raises(InputError, match="one per box"):
        face_quality(two, cams[:1], K, W, H)


def _labellings() -> list[dict[str, str]]:
    out = []
    for f in AXES:
        for t in AXES:
            for lf in AXES:
                try:
                    out.append(complete_labels(f, t, lf))
                except InputError:
                    pass
    return out


@given(labels=st.sampled_from(_labellings()),
       q=st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1))
@settings(max_examples=40, deadline=None)
def test_semantic_boxes_put_the_labelled_faces_on_x_y_z(labels, q):
    R = quat_to_matrix(np.array(q))
    fitted = box(center=(1.0, 2.0, 3.0), dims=(3.0, 1.0, 2.0), R=R)
    sem = semantic_boxes(fitted, [labels])
    vec = {"+x": 0, "-x": 0, "+y": 1, "-y": 1, "+z": 2, "-z": 2}
    for name, axis_col in (("front", 0), ("left", 1), ("top", 2)):
        sign = 1.0 if labels[name][0] == "+" else -1.0
        np.testing.assert_allclose(sem.rotation[0][:, axis_col],
                                   sign * R[:, vec[labels[name]]], atol=1e-12)
        assert sem.dims[0, axis_col] == pytest.approx(fitted.dims[0, vec[labels[name]]])
    # The same space: the same corners, in some order.
    a = np.sort(np.round(fitted.corners()[0], 9), axis=0)
    b = np.sort(np.round(sem.corners()[0], 9), axis=0)
    np.testing.assert_allclose(a, b, atol=1e-8)


def test_semantic_boxes_refuse_bad_labels():
    with pytest.raises(InputError, match="missing or not an axis"):
        semantic_boxes(box(), [{"front": "+x", "left": "+q", "top": "+z"}])
    with pytest.raises(InputError, match="right-handed"):
        semantic_boxes(box(), [{"front": "+x", "left": "-y", "top": "+z"}])
    with pytest.raises(InputError, match="labellings for"):
        semantic_boxes(box(), [])
