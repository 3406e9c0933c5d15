"""Golden files of the exporter tests: compared as they are, rewritten on request."""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from pathlib import Path

import pytest

UPDATE = "WILDLIFT_UPDATE_GOLDEN"


def golden_texts(directory: Path, texts: Mapping[str, str]) -> dict[str, str]:
    """The golden copy of each of ``texts`` (file name under ``directory`` -> what the test
    made). With ``WILDLIFT_UPDATE_GOLDEN=1`` the folder is written from ``texts`` first;
    a missing copy fails the test, saying how to make it."""
    if os.environ.get(UPDATE) == "1":
        shutil.rmtree(directory, ignore_errors=True)
        for name, text in texts.items():
            (directory / name).parent.mkdir(parents=True, exist_ok=True)
            (directory / name).write_text(text)
    missing = [name for name in texts if not (directory / name).is_file()]
    if missing:
        pytest.fail(f"no golden {', '.join(missing)} in {directory}: run with {UPDATE}=1")
    return {name: (directory / name).read_text() for name in texts}
