#!/usr/bin/env bash
# Set up .venv with WildLIFT and its test tools, lint, then run the whole suite (slow tests too).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet torch==2.13.0
.venv/bin/python -m pip install --quiet -e '.[dev,models,ray,eval,gis]'
# TrackEval scores the tracking and Roboflow's trackers are the baselines; both without
# their dependencies, because they ask for the GUI build of OpenCV, which would displace the
# headless one (the eval extra lists what they import).
.venv/bin/python -m pip install --quiet --no-deps trackeval==1.3.0 trackers==2.6.1
# Datumaro parses the KITTI export; it pins pyarrow 25 and OpenCV < 5, so it comes without
# its dependencies too (the dev extra lists the ones it imports).
.venv/bin/python -m pip install --quiet --no-deps datumaro==1.13.12
# The browser tests drive Debian's Chromium through Playwright (never a downloaded browser).
if ! command -v chromium >/dev/null; then
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null
fi
export WILDLIFT_REQUIRE_BROWSER=1
.venv/bin/ruff check .
exec .venv/bin/python -m pytest -n 2 "$@"
