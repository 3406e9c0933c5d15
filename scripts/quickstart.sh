#!/usr/bin/env bash
# Set up .venv with WildLIFT and run the demo (pass demo options through, e.g. --out DIR).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e '.[gis]'  # the demo draws its map too
# The main job: a simulated flight through every stage, exports and the report.
exec .venv/bin/wildlift demo "$@"
