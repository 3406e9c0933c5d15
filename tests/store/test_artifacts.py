"""Content-addressed artifacts: atomic, deterministic, verified on every read."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from store import ArtifactError, ArtifactRef, ArtifactStore


@pytest.fixture
def artifacts(tmp_path) -> ArtifactStore:
    return ArtifactStore(tmp_path / "artifacts")


@settings(max_examples=30, deadline=None)
@given(
    array=hnp.arrays(
        dtype=st.sampled_from([np.float32, np.float64, np.uint8, np.int64, np.bool_]),
        shape=hnp.array_shapes(min_dims=0, max_dims=3, max_side=6),
    )
)
def test_array_round_trip(tmp_path_factory, array):
    store = ArtifactStore(tmp_path_factory.mktemp("a"))
    ref = store.put_array(array)
    back = store.get_array(ref)
    assert back.dtype == array.dtype and back.shape == array.shape
    np.testing.assert_array_equal(back, array)


def test_same_content_same_name_and_file(artifacts):
    points_world = np.arange(24, dtype=np.float32).reshape(2, 4, 3)
    first, second = artifacts.put_array(points_world), artifacts.put_array(points_world.copy())
    assert first == second
    assert artifacts.path(first) == artifacts.root / first.sha256[:2] / f"{first.sha256}.npy"
    assert len(list(artifacts)) == 1


def test_npz_is_deterministic(artifacts):
    arrays = {"depth": np.ones((4, 5), np.float32), "conf": np.zeros((4, 5), np.float32)}
    ref = artifacts.put_arrays(arrays)
    assert artifacts.put_arrays(dict(reversed(list(arrays.items())))) == ref
    back = artifacts.get_arrays(ref)
    assert sorted(back) == ["conf", "depth"]
    np.testing.assert_array_equal(back["depth"], arrays["depth"])


def test_corrupt_bytes_are_detected_on_read_and_by_verify(artifacts):
    ref = artifacts.put_array(np.arange(100, dtype=np.int64))
    path = artifacts.path(ref)
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ArtifactError, match="corrupt"):
        artifacts.get_array(ref)
    assert len(artifacts.verify()) == 1


def test_missing_artifact_and_bad_references(artifacts):
    ref = ArtifactRef(sha256="0" * 64, kind="npy", nbytes=1)
    with pytest.raises(ArtifactError, match="missing"):
        artifacts.get_array(ref)
    with pytest.raises(ArtifactError, match="not an artifact reference"):
        ArtifactRef.from_json({"artifact": "abc"})
    with pytest.raises(ValueError, match="sha256"):
        ArtifactRef(sha256="xyz", kind="npy", nbytes=1)
    assert ArtifactRef.from_json(ref.to_json()) == ref


def test_object_arrays_are_refused(artifacts):
    with pytest.raises(ArtifactError, match="object"):
        artifacts.put_array(np.array([{"a": 1}], dtype=object))
    assert list(artifacts) == []


def test_writes_leave_no_temp_files(artifacts):
    artifacts.put_arrays({"a": np.ones(3)})
    assert not [p for p in artifacts.root.rglob("*") if p.name.startswith(".tmp-")]
