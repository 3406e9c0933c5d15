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
from collections import Counter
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


@dataclass(frozen=True)
class _Truth:
    shown: dict[tuple[int, int], int | None]
    """(frame, our track) -> the true animal that box's mask shows (None: none)."""
    animals: dict[tuple[int, int], dict]
    """(frame, true animal) -> its row of ``animals.parquet``."""
    home: dict

    def latlon(self, east: np.ndarray, north: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ENU metres of the flight's world to latitude and longitude, as its SRT has them."""
        return enu_to_latlon(np.asarray(east), np.asarray(north), self.home["lat"],
                             self.home["lon"])


def _truth(store: SessionLike, video_id: str, flight_dir: Path) -> _Truth:
    animals = pq.read_table(flight_dir / "ground_truth" / "animals.parquet",
                            columns=["frame", "track_id", "cx", "cy", "qw", "qx", "qy", "qz"]
                            ).to_pylist()
    return _Truth({(b["frame"], b["track_id"]): m.track_id
                   for b, m in matched_boxes(store, video_id, flight_dir)},
                  {(a["frame"], a["track_id"]): a for a in animals},
                  json.loads((flight_dir / "scene.json").read_text())["home"])


def score_map(boxes_layer: Path, store: SessionLike, video_id: str, flight_dir: Path
              ) -> MapScores:
    """Score the ``boxes`` layer (a GeoParquet file of `exporters.gis`) of ``video_id``."""
    import geopandas as gpd
    from pyproj import Geod

    layer = gpd.read_parquet(boxes_layer)
    layer = layer[layer["video_id"] == video_id]
    if layer.empty:
        raise InputError(f"{boxes_layer}: no box of video {video_id!r}")
    truth = _truth(store, video_id, flight_dir)
    ours_lon, ours_lat, true_e, true_n, heading, true_heading = [], [], [], [], [], []
    unmatched = 0
    for row in layer.itertuples():
        animal = truth.shown.get((row.frame, row.track_id))
        if animal is None:
            unmatched += 1
            continue
        a = truth.animals[(row.frame, animal)]
        ours_lon.append(row.geometry.x)
        ours_lat.append(row.geometry.y)
        true_e.append(a["cx"])
        true_n.append(a["cy"])
        heading.append(row.heading_deg)
        true_heading.append(_front_bearing(a))
    if not ours_lon:
        raise InputError(f"video {video_id!r}: no placed box shows a true animal")
    lat, lon = truth.latlon(true_e, true_n)
    _, _, distance = Geod(ellps="WGS84").inv(np.array(ours_lon), np.array(ours_lat), lon, lat)
    turn = np.abs((np.array(heading, dtype=float) - np.array(true_heading) + 180) % 360 - 180)
    return MapScores(np.asarray(distance, dtype=float), turn, unmatched)


def _front_bearing(animal: dict) -> float:
    """Compass bearing of the true box's local x (its front) in the ENU world."""
    front = quat_to_matrix(np.array([animal[k] for k in ("qw", "qx", "qy", "qz")]))[:, 0]
    return float(bearing_deg(front[0], front[1]))


@dataclass(frozen=True)
class TrackLineScores:
    """The ``tracks`` layer of one video against the true paths."""

    vertex_error_m: np.ndarray
    """(V,) distance of each line vertex (a track's placed box, in frame order) from the
    true centre of the animal most of the track's masks show, metres."""
    length_ratio: np.ndarray
    """(T,) each line's length over the true path's through the same frames."""

    def summary(self) -> dict[str, float]:
        r = self.length_ratio
        return {"vertices": len(self.vertex_error_m),
                "vertex_median_m": float(np.median(self.vertex_error_m)),
                "tracks": len(r), "length_ratio_median": float(np.median(r)),
                "length_ratio_p10": float(np.quantile(r, 0.1)),
                "length_ratio_p90": float(np.quantile(r, 0.9))}


def score_track_lines(layers: Path, store: SessionLike, video_id: str, flight_dir: Path
                      ) -> TrackLineScores:
    """Score the ``tracks`` layer in ``layers`` (an `exporters.gis` folder: its GeoParquet
    files) of ``video_id``: each line's vertices are its track's boxes in frame order."""
    import geopandas as gpd
    from pyproj import Geod

    tracks = gpd.read_parquet(layers / "tracks.parquet")
    boxes = gpd.read_parquet(layers / "boxes.parquet")
    tracks = tracks[tracks["video_id"] == video_id]
    boxes = boxes[boxes["video_id"] == video_id]
    truth = _truth(store, video_id, flight_dir)
    votes: dict[int, Counter[int]] = {}
    for (_, track), animal in truth.shown.items():
        if animal is not None:
            votes.setdefault(track, Counter())[animal] += 1
    geod = Geod(ellps="WGS84")
    errors, ratios = [], []
    for line in tracks.itertuples():
        if line.track_id not in votes:
            continue
        animal = votes[line.track_id].most_common(1)[0][0]
        frames = sorted(boxes.loc[boxes["track_id"] == line.track_id, "frame"].tolist())
        true_rows = [truth.animals.get((f, animal)) for f in frames]
        keep = [i for i, a in enumerate(true_rows) if a is not None]
        if len(keep) < 2:
            continue
        east = np.array([true_rows[i]["cx"] for i in keep])
        north = np.array([true_rows[i]["cy"] for i in keep])
        lat, lon = truth.latlon(east, north)
        vertices = np.asarray(line.geometry.coords)[keep]
        _, _, distance = geod.inv(vertices[:, 0], vertices[:, 1], lon, lat)
        errors += np.asarray(distance, dtype=float).tolist()
        true_length = float(np.hypot(np.diff(east), np.diff(north)).sum())
        if true_length > 0.5:  # a standing animal's path has no length to compare
            ratios.append(geod.line_length(vertices[:, 0], vertices[:, 1]) / true_length)
    if not errors:
        raise InputError(f"video {video_id!r}: no track line follows a true animal")
    return TrackLineScores(np.array(errors), np.array(ratios))
