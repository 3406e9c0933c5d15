#!/usr/bin/env bash
# Set up .venv with WildLIFT and its test tools, lint, then run the whole suite (slow tests too).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet torch==2.13.0
.venv/bin/python -m pip install --quiet -e '.[dev,models]'
.venv/bin/ruff check .
exec .venv/bin/python -m pytest -n 2 "$@"
