"""The wheel: three import packages, the schemas as data, and it finds them installed."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_wheel_ships_packages_and_schemas_and_finds_them(tmp_path):
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(ROOT),
        ],
        check=True,
    )
    (wheel,) = tmp_path.glob("wildlift-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for required in (
        "wildlift/__init__.py",
        "store/__init__.py",
        "exporters/__init__.py",
        "wildlift/_data/schemas/NoteAdded/v1.json",
        "store/py.typed",
    ):
        assert required in names, required
    assert not any(name.startswith(("tests/", "benchmarks/")) for name in names)

    target = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "-q",
            "--target",
            str(target),
            str(wheel),
        ],
        check=True,
    )
    found = subprocess.run(
        [
            sys.executable,
            "-c",
            "from wildlift.registry import schema_dir, schema_registry; "
            "print(schema_dir()); print(schema_registry().event_types)",
        ],
        capture_output=True,
        text=True,
        check=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(target)},
    ).stdout.splitlines()
    assert found[0] == str(target / "wildlift" / "_data" / "schemas")
    assert "NoteAdded" in found[1]
