"""Draw the README's map from a GeoPackage that `wildlift export gis` wrote (the demo's).

    .venv/bin/python scripts/map_figure.py wildlift-demo/map/wildlift.gpkg docs/map.png

The layers are read with geopandas and drawn in their UTM zone (metres): the drone's path
(a triangle where it starts: a hover has no line), each track's line coloured by species,
a dot where each track begins.
"""

from __future__ import annotations

import sys
from pathlib import Path

import geopandas as gpd
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

COLOURS = {"zebra": "#1b1b1b", "elephant": "#8c6d46", "giraffe": "#d98c1f",
           "rhino": "#6b7b8c"}


def main(package: Path, out: Path) -> None:
    tracks = gpd.read_file(package, layer="tracks")
    drone = gpd.read_file(package, layer="drone")
    epsg = int(tracks["utm_epsg"].iloc[0])
    tracks, drone = tracks.to_crs(epsg), drone.to_crs(epsg)
    origin = tracks.total_bounds[:2]
    fig, ax = plt.subplots(figsize=(7.5, 5.2), dpi=130)
    for line in drone.geometry:
        x, y = line.xy
        x, y = [v - origin[0] for v in x], [v - origin[1] for v in y]
        ax.plot(x, y, "--", color="#3b7dd8", lw=1.2)
        ax.plot(x[0], y[0], "^", color="#3b7dd8", ms=7, label="drone (its path dashed)")
    seen = set()
    for row in tracks.itertuples():
        x, y = row.geometry.xy
        x = [v - origin[0] for v in x]
        y = [v - origin[1] for v in y]
        colour = COLOURS.get(row.species, "#444444")
        label = row.species if row.species not in seen else None
        seen.add(row.species)
        ax.plot(x, y, color=colour, lw=2.0, label=label)
        ax.plot(x[0], y[0], "o", color=colour, ms=4)
        ax.annotate(f"{row.track_id} ({row.grade})", (x[-1], y[-1]), fontsize=7,
                    xytext=(3, 3), textcoords="offset points")
    ax.set_aspect("equal")
    ax.set_xlabel(f"east (m, EPSG:{epsg})")
    ax.set_ylabel("north (m)")
    ax.set_title("The demo's animals on the ground, from wildlift.gpkg (track, coverage grade)",
                 fontsize=9)
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out)


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
