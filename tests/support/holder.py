"""Another process that holds a store's database while a test runs."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import textwrap
from collections.abc import Iterator


@contextlib.contextmanager
def holding(setup: str, teardown: str = "") -> Iterator[subprocess.Popen]:
    """Run ``setup`` (Python) in a child process; yield once it has run; then ``teardown``.

    The child sees the tests' ``sys.path`` so it can import the support modules.
    """
    code = (
        "import sys\n"
        + textwrap.dedent(setup)
        + "\nprint('held', flush=True)\nsys.stdin.readline()\n"
        + textwrap.dedent(teardown)
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    child = subprocess.Popen(
        [sys.executable, "-c", code],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert child.stdout.readline().strip() == "held", "the holder did not start"
        yield child
    finally:
        child.communicate("\n", timeout=30)
        assert child.returncode == 0
