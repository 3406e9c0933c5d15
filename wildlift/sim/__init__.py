"""Synthetic drone flights over wildlife, with exact ground truth and model emulators.

`build_scene` makes a named scenario (`SCENARIOS`, the benchmark `SUITE`); `simulate`
renders it and writes video, DJI-style SRT, ground-truth tables and the emulated CUT3R
and Grounded-SAM-2 outputs to a folder.
"""

from wildlift.sim.emulate import PRESETS as PRESETS
from wildlift.sim.emulate import ReconstructionSettings as ReconstructionSettings
from wildlift.sim.emulate import SegmentationSettings as SegmentationSettings
from wildlift.sim.emulate import reconstruction_preset as reconstruction_preset
from wildlift.sim.scenarios import SCENARIOS as SCENARIOS
from wildlift.sim.scenarios import SUITE as SUITE
from wildlift.sim.scenarios import Scene as Scene
from wildlift.sim.scenarios import build_scene as build_scene
from wildlift.sim.writer import SimOptions as SimOptions
from wildlift.sim.writer import SimSummary as SimSummary
from wildlift.sim.writer import simulate as simulate
from wildlift.sim.writer import write_scene as write_scene
