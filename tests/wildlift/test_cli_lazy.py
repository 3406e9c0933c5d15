"""The CLI lists its commands without importing them (wildlift.cli's `LazyCommand`)."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import entry_points

import click
import pytest

from wildlift.cli import COMMANDS, LazyCommand, main

HEAVY = ("numpy", "duckdb", "pyarrow", "polars", "scipy", "cv2", "torch", "viser", "rerun",
         "rich", "store.directory")


def _placeholders() -> list[LazyCommand]:
    plugins = [entry.load() for entry in entry_points(group="wildlift.commands")]
    own = [LazyCommand(name, target, summary) for name, (target, summary) in COMMANDS.items()]
    return own + plugins


@pytest.mark.parametrize("placeholder", _placeholders(), ids=lambda c: c.name)
def test_a_summary_lists_as_its_command_does(placeholder):
    real = placeholder.load()
    assert isinstance(real, click.Command)
    for limit in (45, 83, 1000):
        assert placeholder.get_short_help_str(limit) == real.get_short_help_str(limit)


def test_every_command_is_listed():
    ctx = click.Context(main)
    listed = set(main.list_commands(ctx))
    assert set(COMMANDS) <= listed
    assert {"export", "replay", "demo"} <= listed


def test_help_imports_none_of_the_numeric_stack():
    probe = ("import sys\n"
             "from wildlift.cli import main\n"
             "try:\n"
             "    main(['--help'])\n"
             "except SystemExit:\n"
             "    pass\n"
             f"print('loaded:' + ','.join(m for m in {HEAVY!r} if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout
    assert "Commands:" in out
    assert out.splitlines()[-1] == "loaded:"


def test_a_used_command_is_the_real_one():
    command = main.get_command(click.Context(main), "query")
    assert not isinstance(command, LazyCommand)
    assert any(p.name == "store_path" for p in command.params)
