"""Per-face visibility and quality (the paper's Equations 5 and 6), pure over arrays.

Everything here works on *semantic* boxes: boxes whose local axes are the animal's
(x front, y left, z top), so `wildlift.geometry.FACES` names the anatomy. `semantic_boxes`
turns a fitted box and its face labels into one; the fitted box may have any of its axes
along the front.

One row i is one box seen by one camera: ``cam2world (N, 4, 4)`` and ``K (N, 3, 3)`` are
that row's frame, so a whole video goes through in one call.

Quality Q = (V + A + D + R) / 4 for a visible face (n . v_hat > threshold), 0 otherwise:

- V = |n . v_hat|, the viewing angle (v_hat from the box centre to the camera centre);
- A = min(1, area / (area_reference * W * H)): the face's projected area inside the image.
  The paper normalises by the image but animals cover 0.1-11 % of it, so the plain share
  would add next to nothing to Q; a face covering ``area_reference`` of the image (2 % by
  default) already scores 1;
- D = 1 - |c - image centre| / (half the image diagonal), clipped to [0, 1], c the
  projected face centre;
- R, foreshortening: the projected face's aspect ratio against its true one,
  min(r, 1 / r) with r = (w' / h') / (w / h). The paper's min(w', h') / max(w', h') would
  score a zebra's flank seen head-on 0.56 for being long; comparing against the face's own
  shape scores it 1 and still falls as cos(angle) when the face tilts away.

A face with a corner at or behind the camera has A = D = R = 0.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from wildlift.errors import InputError
from wildlift.geometry import FACES, OrientedBoxes

VIEW_FACES = FACES[:5]
"""front, back, left, right, top: the bottom is never seen from a drone."""

_AXIS_VECTORS = {
    "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0),
    "-y": (0.0, -1.0, 0.0), "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0),
}


def semantic_boxes(boxes: OrientedBoxes, labels: Sequence[Mapping[str, str]]) -> OrientedBoxes:
    """The same boxes (N) re-axed so that local x is the labelled front, y the left and
    z the top. ``labels`` (N) map at least front, left and top to a signed box axis
    ('+x' ... '-z'), as the ``face_labels`` view does. The box occupies the same space."""
    if len(labels) != len(boxes):
        raise InputError(f"{len(labels)} face labellings for {len(boxes)} boxes")
    P = np.empty((len(boxes), 3, 3))
    for i, lab in enumerate(labels):
        try:
            P[i] = np.array([_AXIS_VECTORS[lab[k]] for k in ("front", "left", "top")]).T
        except KeyError as bad:
            raise InputError(f"face labelling {dict(lab)!r}: {bad} is missing or not an axis"
                             ) from None
    if not np.allclose(np.linalg.det(P), 1.0):
        raise InputError("face labels must be right-handed and perpendicular (left = top x front)")
    dims = np.abs(np.einsum("nji,nj->ni", P, boxes.dims))
    return OrientedBoxes.from_matrices(boxes.center, dims, boxes.rotation @ P)


@dataclass(frozen=True)
class QualitySettings:
    """``visible_threshold``: a face is visible when n . v_hat exceeds it (the paper's 0.1).
    ``area_reference``: share of the image at which the area term A reaches 1."""

    visible_threshold: float = 0.1
    area_reference: float = 0.02

    def __post_init__(self) -> None:
        if not -1.0 <= self.visible_threshold < 1.0:
            raise InputError(f"visible_threshold must be in [-1, 1), got {self.visible_threshold}")
        if not 0.0 < self.area_reference <= 1.0:
            raise InputError(f"area_reference must be in (0, 1], got {self.area_reference}")


@dataclass(frozen=True)
class FaceQuality:
    """Per box and view face (N, 5), VIEW_FACES order."""

    cos_view: np.ndarray
    """(N, 5) n . v_hat, signed."""
    visible: np.ndarray
    """(N, 5) bool, cos_view > visible_threshold."""
    v: np.ndarray
    """(N, 5) |cos_view| where visible, else 0."""
    a: np.ndarray
    """(N, 5) area term."""
    d: np.ndarray
    """(N, 5) centrality term."""
    r: np.ndarray
    """(N, 5) foreshortening term."""
    q: np.ndarray
    """(N, 5) (v + a + d + r) / 4 where visible, else 0."""
    area_px: np.ndarray
    """(N, 5) projected face area inside the image, pixels."""


def _shoelace(poly: np.ndarray) -> np.ndarray:
    """Unsigned areas (...) of polygons (..., V, 2)."""
    x, y = poly[..., 0], poly[..., 1]
    return 0.5 * np.abs(np.sum(x * np.roll(y, -1, -1) - np.roll(x, -1, -1) * y, axis=-1))


def _clip_area(poly: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Area of the convex polygon (V, 2) inside the rectangle [lo, hi] (Sutherland-Hodgman)."""
    pts = list(poly)
    for axis in (0, 1):
        for bound, keep in ((lo[axis], np.greater_equal), (hi[axis], np.less_equal)):
            out = []
            for k, p in enumerate(pts):
                q = pts[(k + 1) % len(pts)]
                p_in, q_in = keep(p[axis], bound), keep(q[axis], bound)
                if p_in:
                    out.append(p)
                if p_in != q_in:
                    t = (bound - p[axis]) / (q[axis] - p[axis])
                    out.append(p + t * (q - p))
            pts = out
            if len(pts) < 3:
                return 0.0
    return float(_shoelace(np.array(pts)))


def _check_cameras(n: int, cam2world: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c2w = np.asarray(cam2world, dtype=float)
    k = np.asarray(K, dtype=float)
    if c2w.shape == (4, 4):
        c2w = np.broadcast_to(c2w, (n, 4, 4))
    if k.shape == (3, 3):
        k = np.broadcast_to(k, (n, 3, 3))
    if c2w.shape != (n, 4, 4) or k.shape != (n, 3, 3):
        raise InputError(f"cameras must be (4, 4) / (3, 3) or one per box ({n}); got "
                         f"cam2world {c2w.shape}, K {k.shape}")
    return c2w, k


def face_quality(boxes: OrientedBoxes, cam2world: np.ndarray, K: np.ndarray, width: int,
                 height: int, settings: QualitySettings | None = None) -> FaceQuality:
    """Visibility and the quality terms of the view faces of semantic ``boxes`` (N), each
    seen by its own camera (``cam2world (N, 4, 4)``, ``K (N, 3, 3)``, OpenCV; one shared
    (4, 4) / (3, 3) camera is broadcast) in a ``width`` x ``height`` image."""
    settings = settings or QualitySettings()
    n = len(boxes)
    c2w, k = _check_cameras(n, cam2world, K)
    if width < 1 or height < 1:
        raise InputError(f"image size must be positive, got {width}x{height}")
    eye = c2w[:, :3, 3]
    normals = boxes.face_normals()[:, :5]  # (N, 5, 3)
    to_eye = eye - boxes.center
    with np.errstate(invalid="ignore", divide="ignore"):
        v_hat = to_eye / np.linalg.norm(to_eye, axis=1, keepdims=True)
    cos_view = np.nan_to_num(np.einsum("nfi,ni->nf", normals, v_hat))
    visible = cos_view > settings.visible_threshold

    # Face corners and centres in each row's camera, then pixels.
    world2cam_R = np.transpose(c2w[:, :3, :3], (0, 2, 1))
    world2cam_t = -np.einsum("nij,nj->ni", world2cam_R, eye)
    corners = boxes.face_corners()[:, :5]  # (N, 5, 4, 3)
    centers = boxes.face_centers()[:, :5]
    cam = np.einsum("nij,nfkj->nfki", world2cam_R, corners) + world2cam_t[:, None, None]
    cam_c = np.einsum("nij,nfj->nfi", world2cam_R, centers) + world2cam_t[:, None]
    in_front = np.all(cam[..., 2] > 1e-9, axis=-1) & (cam_c[..., 2] > 1e-9)
    z = np.where(cam[..., 2:] > 1e-9, cam[..., 2:], 1.0)
    zc = np.where(cam_c[..., 2:] > 1e-9, cam_c[..., 2:], 1.0)
    fxy, cxy, skew = k[:, [0, 1], [0, 1]], k[:, :2, 2], k[:, 0, 1]
    xy = cam[..., :2] / z
    uv = xy * fxy[:, None, None] + cxy[:, None, None]
    uv[..., 0] += skew[:, None, None] * xy[..., 1]
    xyc = cam_c[..., :2] / zc
    uv_c = xyc * fxy[:, None] + cxy[:, None]
    uv_c[..., 0] += skew[:, None] * xyc[..., 1]

    # Area inside the image: whole quads at once, the few that cross the border clipped.
    lo, hi = np.array([-0.5, -0.5]), np.array([width - 0.5, height - 0.5])
    area = _shoelace(uv)
    inside = np.all((uv >= lo) & (uv <= hi), axis=(-1, -2))
    for i, f in zip(*np.nonzero(in_front & ~inside), strict=True):
        area[i, f] = _clip_area(uv[i, f], lo, hi)
    area = np.where(in_front, area, 0.0)
    a = np.minimum(1.0, area / (settings.area_reference * width * height))

    half_diagonal = 0.5 * np.hypot(width, height)
    centre = np.array([(width - 1) / 2, (height - 1) / 2])
    d = np.clip(1.0 - np.linalg.norm(uv_c - centre, axis=-1) / half_diagonal, 0.0, 1.0)

    # Projected width / height: distances between the midpoints of opposite edges.
    w_proj = np.linalg.norm(uv[..., 1, :] + uv[..., 2, :] - uv[..., 0, :] - uv[..., 3, :],
                            axis=-1) / 2
    h_proj = np.linalg.norm(uv[..., 2, :] + uv[..., 3, :] - uv[..., 0, :] - uv[..., 1, :],
                            axis=-1) / 2
    tangent = np.array([[1, 2], [1, 2], [0, 2], [0, 2], [0, 1]])  # face -> its two axes
    true_w, true_h = boxes.dims[:, tangent[:, 0]], boxes.dims[:, tangent[:, 1]]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = (w_proj / h_proj) / (true_w / true_h)
        r = np.nan_to_num(np.minimum(ratio, 1.0 / ratio))
    d, r = np.where(in_front, d, 0.0), np.where(in_front, r, 0.0)

    v = np.where(visible, np.abs(cos_view), 0.0)
    q = np.where(visible, (v + a + d + r) / 4.0, 0.0)
    return FaceQuality(cos_view=cos_view, visible=visible, v=v, a=a, d=d, r=r, q=q,
                       area_px=area)
