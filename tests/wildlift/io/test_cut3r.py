from __future__ import annotations

import hashlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wildlift.errors import InputError
from wildlift.geometry import intrinsics
from wildlift.io.cut3r import Cut3rFrame, Cut3rLayout, frame_indices, read_frame, write_frame


@pytest.mark.parametrize("size, model, crop", [
    ((1920, 1080), (512, 288), (0, 0)),   # 16:9 video: no crop
    ((3840, 2160), (512, 288), (0, 0)),
    ((5472, 3078), (512, 288), (0, 0)),   # KABR's Air 2S
    ((4000, 3000), (512, 384), (0, 0)),   # 4:3 stills
    ((512, 512), (512, 384), (0, 64)),    # CUT3R crops squares to 4:3
    ((1000, 700), (512, 352), (0, 3)),    # 512 x 358 cropped to a multiple of 16
    ((240, 136), (512, 288), (0, 1)),     # small inputs are enlarged to 512 x 290
])
def test_layout_matches_cut3rs_resize_and_crop(size, model, crop):
    layout = Cut3rLayout.for_frame(*size)
    assert layout.model == model and layout.crop == crop
    assert model[0] % 16 == 0 and model[1] % 16 == 0


@settings(max_examples=60, deadline=None)
@given(w=st.integers(32, 6000), h=st.integers(32, 6000))
def test_pixel_maps_are_inverse_and_agree_with_the_intrinsics(w, h):
    layout = Cut3rLayout.for_frame(w, h)
    rng = np.random.default_rng(w * 7 + h)
    uv = rng.uniform(0, [w, h], (50, 2))
    assert np.allclose(layout.model_to_original(layout.original_to_model(uv)), uv)
    K = intrinsics(0.9 * w, 0.9 * w, w / 2, h / 2)
    Km = layout.model_intrinsics(K)
    points = rng.uniform([-1, -1, 2], [1, 1, 9], (50, 3))
    projected = points @ K.T
    projected_model = points @ Km.T
    assert np.allclose(layout.original_to_model(projected[:, :2] / projected[:, 2:]),
                       projected_model[:, :2] / projected_model[:, 2:])
    assert np.allclose(layout.original_intrinsics(Km), K)


def test_model_image_has_the_model_size():
    layout = Cut3rLayout.for_frame(640, 640)
    image = np.zeros((640, 640, 3), np.uint8)
    assert layout.to_model_image(image).shape == (384, 512, 3)


def _frame(seed: int) -> Cut3rFrame:
    rng = np.random.default_rng(seed)
    pose = np.eye(4)
    pose[:3, 3] = rng.normal(size=3)
    return Cut3rFrame(pose, intrinsics(300.0, 300.0, 256, 144),
                      rng.uniform(1, 9, (288, 512)).astype(np.float32),
                      rng.uniform(1, 30, (288, 512)).astype(np.float32))


def test_views_round_trip_and_the_same_view_gives_the_same_bytes(tmp_path):
    for i in range(3):
        write_frame(tmp_path / "a", i, _frame(i))
    write_frame(tmp_path / "b", 0, _frame(0))
    assert frame_indices(tmp_path / "a") == [0, 1, 2]
    back = read_frame(tmp_path / "a", 1)
    want = _frame(1)
    assert np.allclose(back.cam2world, want.cam2world, atol=1e-6)
    assert np.array_equal(back.depth, want.depth) and np.array_equal(back.conf, want.conf)
    with np.load(tmp_path / "a" / "camera" / "000001.npz") as npz:
        assert set(npz.files) == {"pose", "intrinsics"}
    digest = [hashlib.sha256((tmp_path / d / "camera" / "000000.npz").read_bytes()).hexdigest()
              for d in "ab"]
    assert digest[0] == digest[1]


def test_damaged_folders_are_one_line_errors(tmp_path):
    with pytest.raises(InputError, match="no camera/"):
        frame_indices(tmp_path)
    write_frame(tmp_path, 0, _frame(0))
    (tmp_path / "depth" / "000000.npy").write_bytes(b"junk")
    with pytest.raises(InputError, match="view 000000 is unreadable"):
        read_frame(tmp_path, 0)
    (tmp_path / "camera" / "last.npz").write_bytes(b"")
    with pytest.raises(InputError, match="named by view number"):
        frame_indices(tmp_path)
