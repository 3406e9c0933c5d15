"""docs/cli.md is what scripts/cli_reference.py writes: the reference never drifts.

That every command's help has an example is tests/wildlift/test_cli_store.py's job.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "cli_reference.py"


def _load_generator():
    spec = importlib.util.spec_from_file_location("cli_reference", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_docs_cli_md_is_up_to_date():
    generator = _load_generator()
    assert generator.DOC.read_text(encoding="utf-8") == generator.render(), (
        "docs/cli.md is out of date: run python scripts/cli_reference.py"
    )
