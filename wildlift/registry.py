"""Where WildLIFT's event schemas live, and the store configured with them."""

from __future__ import annotations

import functools
from pathlib import Path

from store import SchemaRegistry
from wildlift.errors import WildliftError
from wildlift.events import UPCASTERS


def schema_dir() -> Path:
    """The ``schemas/`` folder: inside the installed wheel, or at the source root."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "_data" / "schemas", here.parent / "schemas"):
        if candidate.is_dir():
            return candidate
    raise WildliftError(f"event schemas not found beside {here}; reinstall WildLIFT")


@functools.cache
def schema_registry() -> SchemaRegistry:
    """Every event schema with its upcasters (loaded once)."""
    return SchemaRegistry.from_dir(schema_dir(), UPCASTERS)
