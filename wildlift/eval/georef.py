"""Scoring the map (``wildlift export gis``) against a simulated flight's truth.

The layer is read back with geopandas (the reader QGIS users' scripts use), each point is
tied to the true animal its box's mask shows (`matched_boxes`), and the error is the
geodesic distance on the WGS84 ellipsoid (PROJ) between the point and where the simulator
put that animal: its true centre in the flight's east-north-up world, carried to latitude
and longitude from the GPS home point the way the simulator wrote the telemetry
(`wildlift.sim.telemetry.enu_to_latlon`, itself checked against PROJ's geodesic).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from wildlift.errors import InputError
from wildlift.eval.boxes import matched_boxes
from wildlift.geometry import quat_to_matrix
from wildlift.geometry.georef import bearing_deg
from wildlift.session import SessionLike
from wildlift.sim.telemetry import enu_to_latlon


@dataclass(frozen=True)
class MapScores:
    """Errors of the placed boxes of one video that show a true animal (N)."""

    error_m: np.ndarray
    """(N,) horizontal distance from the true centre, metres."""
    heading_error_deg: np.ndarray
    """(N,) |compass heading - the true front's|, degrees in [0, 180]."""
    unmatched: int
    """Placed boxes whose mask shows no true animal."""

    def summary(self) -> dict[str, float]:
        e, h = self.error_m, self.heading_error_deg
        return {"n": len(e), "median_m": float(np.median(e)), "p90_m": float(np.quantile(e, 0.9)),
                "max_m": float(e.max()), "heading_median_deg": float(np.median(h)),
                "unmatched": self.unmatched}


def score_map(boxes_layer: Path, store: SessionLike, video_id: str, flight_dir: Path
              ) -> MapScores:
    """Score the ``boxes`` layer (a GeoParquet file of `exporters.gis`) of ``video_id``."""
    import geopandas as gpd
    from pyproj import Geod

    layer = gpd.read_parquet(boxes_layer)
    layer = layer[layer["video_id"] == video_id]
    if layer.empty:
        raise InputError(f"{boxes_layer}: no box of video {video_id!r}")
    truth_of = {(b["frame"], b["track_id"]): m.track_id
                for b, m in matched_boxes(store, video_id, flight_dir)}
    home = json.loads((flight_dir / "scene.json").read_text())["home"]
    animals = pq.read_table(flight_dir / "ground_truth" / "animals.parquet",
                            columns=["frame", "track_id", "cx", "cy", "qw", "qx", "qy", "qz"]
                            ).to_pylist()
    true_at = {(a["frame"], a["track_id"]): a for a in animals}
    ours_lon, ours_lat, true_e, true_n, heading, true_heading = [], [], [], [], [], []
    unmatched = 0
    for row in layer.itertuples():
        animal = truth_of.get((row.frame, row.track_id))
        if animal is None:
            unmatched += 1
            continue
        a = true_at[(row.frame, animal)]
        ours_lon.append(row.geometry.x)
        ours_lat.append(row.geometry.y)
        true_e.append(a["cx"])
        true_n.append(a["cy"])
        heading.append(row.heading_deg)
        true_heading.append(_front_bearing(a))
    if not ours_lon:
        raise InputError(f"video {video_id!r}: no placed box shows a true animal")
    lat, lon = enu_to_latlon(np.array(true_e), np.array(true_n), home["lat"], home["lon"])
    _, _, distance = Geod(ellps="WGS84").inv(np.array(ours_lon), np.array(ours_lat), lon, lat)
    turn = np.abs((np.array(heading, dtype=float) - np.array(true_heading) + 180) % 360 - 180)
    return MapScores(np.asarray(distance, dtype=float), turn, unmatched)


def _front_bearing(animal: dict) -> float:
    """Compass bearing of the true box's local x (its front) in the ENU world."""
    front = quat_to_matrix(np.array([animal[k] for k in ("qw", "qx", "qy", "qz")]))[:, 0]
    return float(bearing_deg(front[0], front[1]))
