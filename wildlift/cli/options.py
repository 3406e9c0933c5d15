"""Options that many commands share (kept apart so that a command imports only click for
them)."""

from __future__ import annotations

from pathlib import Path

import click

store_option = click.option(
    "--store",
    "store_path",
    type=click.Path(path_type=Path, file_okay=False),
    envvar="WILDLIFT_STORE",
    default="./wildlift-store",
    show_default=True,
    help="The store folder (or $WILDLIFT_STORE).",
)
