"""Content-addressed artifacts for large arrays (pointmaps, confidence maps).

An artifact is ``artifacts/<sha256[:2]>/<sha256>.npy`` (one array) or ``.npz`` (named
arrays), written atomically before the event that names it. The hash is of the file's
bytes, and it is checked on every read. ``.npz`` files are written with fixed zip
timestamps so the same arrays always give the same hash.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import re
import zipfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from store.errors import ArtifactError
from store.fsutil import atomic_writer

_SHA_RE = re.compile(r"^[0-9a-f]{64}$")
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


@dataclasses.dataclass(frozen=True, kw_only=True, slots=True)
class ArtifactRef:
    """How an event names an artifact; ``to_json`` is what goes in the payload."""

    sha256: str
    """Hex sha256 of the file's bytes."""
    kind: Literal["npy", "npz"]
    nbytes: int
    """Size of the file."""

    def __post_init__(self) -> None:
        if not _SHA_RE.match(self.sha256):
            raise ValueError(f"sha256 must be 64 lowercase hex digits, got {self.sha256!r}")
        if self.kind not in ("npy", "npz"):
            raise ValueError(f"kind must be 'npy' or 'npz', got {self.kind!r}")

    def to_json(self) -> dict[str, Any]:
        return {"artifact": self.sha256, "kind": self.kind, "nbytes": self.nbytes}

    @classmethod
    def from_json(cls, value: Mapping[str, Any]) -> ArtifactRef:
        try:
            return cls(sha256=value["artifact"], kind=value["kind"], nbytes=int(value["nbytes"]))
        except (KeyError, TypeError, ValueError) as error:
            raise ArtifactError(f"not an artifact reference: {value!r} ({error})") from None


def _npy_bytes(array: npt.NDArray[Any]) -> bytes:
    if array.dtype.hasobject:
        raise ArtifactError("object arrays cannot be stored as artifacts")
    buffer = io.BytesIO()
    # not ascontiguousarray: it turns 0-d arrays into 1-d ones
    np.save(
        buffer, array if array.flags.c_contiguous else array.copy(order="C"), allow_pickle=False
    )
    return buffer.getvalue()


def _npz_bytes(arrays: Mapping[str, npt.NDArray[Any]]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, _npy_bytes(np.asarray(arrays[name])))
    return buffer.getvalue()


class ArtifactStore:
    """The ``artifacts/`` folder of a store."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)

    def path(self, ref: ArtifactRef | str, kind: str | None = None) -> Path:
        sha, kind = (ref.sha256, ref.kind) if isinstance(ref, ArtifactRef) else (ref, kind)
        if not _SHA_RE.match(sha):
            raise ArtifactError(f"not a sha256: {sha!r}")
        return self.root / sha[:2] / f"{sha}.{kind}"

    def _put(self, data: bytes, kind: Literal["npy", "npz"]) -> ArtifactRef:
        ref = ArtifactRef(sha256=hashlib.sha256(data).hexdigest(), kind=kind, nbytes=len(data))
        final = self.path(ref)
        if not final.exists():  # same bytes, same name: already there
            try:
                with atomic_writer(final, exclusive=True) as handle:
                    handle.write(data)
            except FileExistsError:
                pass  # another writer published the same content first
        return ref

    def put_array(self, array: npt.ArrayLike) -> ArtifactRef:
        """Store one array as ``.npy``."""
        return self._put(_npy_bytes(np.asarray(array)), "npy")

    def put_arrays(self, arrays: Mapping[str, npt.ArrayLike]) -> ArtifactRef:
        """Store named arrays as a deterministic ``.npz``."""
        if not arrays:
            raise ArtifactError("put_arrays needs at least one array")
        return self._put(_npz_bytes({k: np.asarray(v) for k, v in arrays.items()}), "npz")

    def _read_verified(self, ref: ArtifactRef) -> bytes:
        path = self.path(ref)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise ArtifactError(f"artifact {ref.sha256} is missing ({path})") from None
        if hashlib.sha256(data).hexdigest() != ref.sha256:
            raise ArtifactError(
                f"artifact {ref.sha256} is corrupt: its bytes do not match its hash"
            )
        return data

    def get_array(self, ref: ArtifactRef) -> npt.NDArray[Any]:
        """Read an ``.npy`` artifact, verifying its hash."""
        if ref.kind != "npy":
            raise ArtifactError(f"artifact {ref.sha256} is {ref.kind}; use get_arrays")
        return np.load(io.BytesIO(self._read_verified(ref)), allow_pickle=False)

    def get_arrays(self, ref: ArtifactRef) -> dict[str, npt.NDArray[Any]]:
        """Read an ``.npz`` artifact, verifying its hash."""
        if ref.kind != "npz":
            raise ArtifactError(f"artifact {ref.sha256} is {ref.kind}; use get_array")
        with np.load(io.BytesIO(self._read_verified(ref)), allow_pickle=False) as archive:
            return {name: archive[name] for name in archive.files}

    def __iter__(self) -> Iterator[tuple[str, Path]]:
        """``(sha256, path)`` of every artifact file (not the temporary files of a write
        that a crash interrupted: they were never published under a hash)."""
        if not self.root.is_dir():
            return
        for path in sorted(self.root.glob("??/*.np[yz]")):
            if _SHA_RE.fullmatch(path.stem):
                yield path.stem, path

    def leftovers(self) -> list[Path]:
        """Temporary files of interrupted writes: harmless, removable."""
        if not self.root.is_dir():
            return []
        return sorted(p for p in self.root.glob("??/*") if not _SHA_RE.fullmatch(p.stem))

    def verify(self) -> list[str]:
        """Problems found: files whose bytes do not match their names."""
        problems = []
        for sha, path in self:
            digest = hashlib.sha256()
            with open(path, "rb") as handle:
                for block in iter(lambda: handle.read(1 << 20), b""):
                    digest.update(block)
            if digest.hexdigest() != sha:
                problems.append(f"{path.relative_to(self.root)}: bytes do not match the hash")
        return problems

    def stats(self) -> tuple[int, int]:
        """``(count, total bytes)``."""
        sizes = [path.stat().st_size for _, path in self]
        return len(sizes), sum(sizes)
