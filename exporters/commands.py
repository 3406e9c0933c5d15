"""The commands this package plugs into ``wildlift`` (the ``wildlift.commands`` entry
point), by name and summary: their modules load when a command is used."""

from __future__ import annotations

from wildlift.cli import LazyCommand

export = LazyCommand("export", "exporters.cli:export",
                     "Export the boxes and views as training data or queryable catalogs.")
replay = LazyCommand("replay", "exporters.cli:replay",
                     "A Rerun recording of the survey: frames, masks, cameras, points, boxes, "
                     "tracks, face quality, and the annotation history on its own timeline.")
demo = LazyCommand("demo", "exporters.demo:demo_command",
                   "Try all of WildLIFT on a simulated flight, no footage or models needed: "
                   "render the scene, run every stage (synthetic reconstruction and "
                   "segmentation), draw the viewpoint report, export KITTI, Omni3D, the "
                   "catalog, the map layers and a Rerun recording, print each animal's "
                   "bilateral completeness, answer a few questions in SQL, and print what to "
                   "try next.")
