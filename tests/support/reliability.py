"""Figures for RELIABILITY.md, recorded by the tests that measure them.

A test calls `record` with what it tried and what survived; when
``WILDLIFT_RELIABILITY_OUT`` names a folder (scripts/reliability.py sets it), each call
appends one JSON line to ``figures.jsonl`` there, and the script writes RELIABILITY.md
from them. Without it, `record` does nothing: the assertions are the test.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def record(category: str, case: str, **figures: Any) -> None:
    """One row of RELIABILITY.md: ``category`` (bad input, fuzzing, faults, load,
    security), ``case`` (what was tried) and its figures (JSON-able)."""
    out = os.environ.get("WILDLIFT_RELIABILITY_OUT")
    if not out:
        return
    path = Path(out) / "figures.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", encoding="utf-8") as f:
        f.write(json.dumps({"category": category, "case": case, **figures}) + "\n")
