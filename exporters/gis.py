"""GIS layers: every exported box on the map, the tracks as lines and the drone's own path,
as a GeoPackage (for QGIS) and GeoParquet.

Layout under ``out_dir``::

    wildlift.gpkg        layers boxes (points), tracks (lines), drone (3D lines)
    boxes.parquet        the same three layers as GeoParquet, one file each
    tracks.parquet
    drone.parquet

Geometries are WGS84 longitude and latitude (EPSG:4326); each row also carries its
position in the flight's UTM zone (``utm_epsg``, ``utm_e``, ``utm_n``, metres).

Where a box is (docs/architecture.md §6.10): its centre in the frame's camera axes, turned
to east-north-up by that frame's gimbal angles and made metres by the video's scale
(`wildlift.geometry.georef.offsets_enu`), is an offset from the drone, and the drone's GPS
position plus that offset on the WGS84 ellipsoid (PROJ's geodesic) is the animal's ground
position; ``ground_alt_m`` is the box's bottom above sea level (the drone's ``abs_alt``
plus the offset's up, less half the box's height). Only a video whose telemetry has GPS
and gimbal angles and whose fit measured a metric scale (`video_scale`) can be placed;
the others are left out and named.

Columns, ``boxes``: video_id, track_id, frame, source_frame, t, local_time (the cue's
clock, naive local time), species, grade (the track's coverage grade), viewpoint (the
frame's Wildbook viewpoint), occlusion_pct, heading_deg (the animal's front, compass
bearing), length_m, width_m, height_m, ground_alt_m, source, reviewed, utm_*.
``tracks`` (one line per track of two or more placed boxes, a vertex at each in frame
order, on the track's smoothed path: `wildlift.geometry.smooth`): video_id, track_id,
species, grade, diversity, n_boxes, first_frame, last_frame, start_time, end_time,
duration_s, distance_m (along the line, in UTM metres), mean_speed_m_s.
``drone`` (one line per video, Z = ``abs_alt``): video_id, n_frames, start_time, end_time,
distance_m, min_rel_alt_m, max_rel_alt_m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from exporters.source import ExportSet, VideoExport, inside, prepare_out_dir
from wildlift.errors import ExportError
from wildlift.geometry.georef import bearing_deg, offsets_enu
from wildlift.geometry.smooth import ACCELERATION, path_length, smooth_path
from wildlift.session import Session, SessionLike, as_session

GEOPACKAGE = "wildlift.gpkg"
BOX_COLUMNS = ("video_id", "track_id", "frame", "source_frame", "t", "local_time", "species",
               "grade", "viewpoint", "occlusion_pct", "heading_deg", "length_m", "width_m",
               "height_m", "ground_alt_m", "source", "reviewed", "utm_epsg", "utm_e",
               "utm_n")
TRACK_COLUMNS = ("video_id", "track_id", "species", "grade", "diversity", "n_boxes",
                 "first_frame", "last_frame", "start_time", "end_time", "duration_s",
                 "distance_m", "mean_speed_m_s", "utm_epsg")
DRONE_COLUMNS = ("video_id", "n_frames", "start_time", "end_time", "distance_m",
                 "min_rel_alt_m", "max_rel_alt_m")
LAYERS = ("boxes", "tracks", "drone")
GEOMETRY_TYPES = {"boxes": "Point", "tracks": "LineString", "drone": "LineString Z"}
WGS84 = "EPSG:4326"
SIGMA_FLOOR_M = 0.3
SIGMA_PER_RANGE = 0.03


@dataclass(frozen=True)
class GisResult:
    """What `export_gis` wrote."""

    out_dir: Path
    files: list[Path]
    n_boxes: int
    n_tracks: int
    n_videos: int
    utm_epsg: int
    left_out: dict[str, str]
    """Video id -> why it could not be placed."""
    n_unplaced: int
    """Boxes of placed videos on frames without GPS or gimbal angles."""

    @property
    def n_bytes(self) -> int:
        return sum(f.stat().st_size for f in self.files)


def export_gis(data: ExportSet, out_dir: Path, store: SessionLike, *,
               attitude: str = "frame", scale: str = "frame", smoothing: bool = True,
               acceleration: float = ACCELERATION) -> GisResult:
    """Write the layers of ``data``'s boxes (an `ExportSet` in reconstruction units) under
    ``out_dir``; ``store`` gives the telemetry, the coverage and the viewpoints.
    ``attitude`` as `wildlift.geometry.georef.ATTITUDES`; ``scale`` is ``frame`` (each
    frame's own metres per unit where the fit measured it, else the video's) or ``video``
    (the video's for every frame); ``smoothing`` draws the tracks through the smoothed
    path (`wildlift.geometry.smooth.smooth_path`, with ``acceleration``), else through the
    boxes."""
    try:
        import geopandas as gpd
        from shapely import LineString, Point
    except ImportError:
        raise ExportError("the GIS layers need geopandas: pip install 'wildlift[gis]'; "
                          "nothing was written") from None

    placed: list[tuple[VideoExport, dict[str, np.ndarray], dict[str, Any]]] = []
    left_out: dict[str, str] = {}
    n_unplaced = 0
    session = as_session(store)
    with session.reading():
        for video in data.videos:
            telemetry = telemetry_of(session, video.video_id)
            why = unplaceable(video, telemetry)
            if why:
                left_out[video.video_id] = why
                continue
            rows = place_boxes(video, telemetry, attitude=attitude, scale_mode=scale)
            n_unplaced += len(video.frames) - len(rows["frame"])
            placed.append((video, rows, telemetry | _views(session, video.video_id)))
    if not placed:
        reasons = "; ".join(f"{v}: {why}" for v, why in left_out.items())
        raise ExportError(f"nothing to place on a map: {reasons}; nothing was written")
    if not any(len(r["frame"]) for _, r, _ in placed):
        raise ExportError("nothing to place on a map: no selected box is on a frame with GPS "
                          "and gimbal angles; nothing was written")
    lon = np.concatenate([r["lon"] for _, r, _ in placed])
    lat = np.concatenate([r["lat"] for _, r, _ in placed])
    epsg = utm_epsg(float(np.median(lon)), float(np.median(lat)))
    to_utm = _utm(epsg)

    boxes, tracks, drone = [], [], []
    for video, rows, extra in placed:
        east, north = to_utm(rows["lon"], rows["lat"])
        for i in range(len(rows["frame"])):
            boxes.append(_box_record(video, rows, extra, i, epsg, east[i], north[i]))
        tracks += _track_records(video, rows, extra, east, north, epsg,
                                 acceleration if smoothing else None)
        drone.append(_drone_record(video.video_id, extra, to_utm))
    point_rows = [dict(r, geometry=Point(r.pop("_lon"), r.pop("_lat"))) for r in boxes]
    line_rows = [dict(r, geometry=LineString(r.pop("_coords"))) for r in tracks]
    drone_rows = [dict(r, geometry=LineString(r.pop("_coords"))) for r in drone]

    out = prepare_out_dir(out_dir)
    frames = {"boxes": _layer(gpd, point_rows, BOX_COLUMNS),
              "tracks": _layer(gpd, line_rows, TRACK_COLUMNS),
              "drone": _layer(gpd, drone_rows, DRONE_COLUMNS)}
    for layer in LAYERS:
        frame = frames[layer]
        frame.to_file(inside(out, GEOPACKAGE), layer=layer, driver="GPKG", engine="pyogrio",
                      geometry_type=GEOMETRY_TYPES[layer])
        frame.to_parquet(inside(out, f"{layer}.parquet"), index=False)
    files = sorted(p for p in out.rglob("*") if p.is_file())
    return GisResult(out, files, len(boxes), len(tracks), len(placed), epsg, left_out,
                     n_unplaced)


def _layer(gpd: Any, rows: list[dict[str, Any]], columns: tuple[str, ...]) -> Any:
    """A layer of ``rows`` in ``columns``' order; an empty one keeps its columns (a
    selection whose tracks have one box each has no lines)."""
    import pandas as pd

    frame = pd.DataFrame(rows, columns=[*columns, "geometry"])
    return gpd.GeoDataFrame(frame, geometry="geometry", crs=WGS84)


def utm_epsg(lon: float, lat: float) -> int:
    """The EPSG code of the WGS84 UTM zone of (lon, lat): 326zz north of the equator, 327zz
    south; six-degree zones from 180 W, with the grid's exceptions (zone 32 widened over
    south-west Norway, 31-37 odd only over Svalbard), which EPSG's areas of use leave out."""
    if not (-180.0 <= lon <= 180.0 and -80.0 <= lat <= 84.0):
        raise ExportError(f"({lon}, {lat}) is outside the UTM grid (80 S to 84 N)")
    zone = min(int((lon + 180.0) // 6) + 1, 60)
    if 56.0 <= lat < 64.0 and 3.0 <= lon < 12.0:
        zone = 32
    elif 72.0 <= lat <= 84.0 and 0.0 <= lon < 42.0:
        zone = 31 if lon < 9.0 else 33 if lon < 21.0 else 35 if lon < 33.0 else 37
    return (32600 if lat >= 0 else 32700) + zone


def _utm(epsg: int, *, inverse: bool = False):
    """lon, lat -> UTM east, north (or back, ``inverse``)."""
    from pyproj import Transformer

    crs = (f"EPSG:{epsg}", WGS84) if inverse else (WGS84, f"EPSG:{epsg}")
    transformer = Transformer.from_crs(*crs, always_xy=True)
    return lambda lon, lat: transformer.transform(np.asarray(lon), np.asarray(lat))


def telemetry_of(session: Session, video_id: str) -> dict[str, Any]:
    """What placing ``video_id``'s boxes reads: each frame's telemetry, the video's scale and
    each frame's own."""
    rows = session.rows(
        "SELECT frame, local_time, lat, lon, rel_alt, abs_alt, gimbal_yaw, gimbal_pitch, "
        "gimbal_roll FROM frames WHERE video_id = ? ORDER BY frame", [video_id])
    scale = session.rows("SELECT metres_per_unit FROM video_scale WHERE video_id = ?",
                         [video_id])
    per_frame = session.rows("SELECT frame, metres_per_unit FROM frame_scale "
                             "WHERE video_id = ?", [video_id])
    return {"frames": {r["frame"]: r for r in rows},
            "scale": scale[0]["metres_per_unit"] if scale else None,
            "frame_scale": {r["frame"]: r["metres_per_unit"] for r in per_frame}}


def _views(session: Session, video_id: str) -> dict[str, Any]:
    coverage = session.rows("SELECT track_id, grade, diversity FROM coverage "
                            "WHERE video_id = ?", [video_id])
    views = session.rows("SELECT track_id, frame, wildbook FROM frame_viewpoints "
                         "WHERE video_id = ?", [video_id])
    return {"coverage": {r["track_id"]: r for r in coverage},
            "viewpoints": {(r["track_id"], r["frame"]): r["wildbook"] for r in views}}


def _placeable(frame: dict[str, Any] | None) -> bool:
    return frame is not None and all(frame[k] is not None for k in (
        "lat", "lon", "abs_alt", "gimbal_yaw", "gimbal_pitch"))


def unplaceable(video: VideoExport, telemetry: dict[str, Any]) -> str | None:
    """Why the video cannot be placed on a map, None when it can."""
    frames = telemetry["frames"].values()
    if not any(f["lat"] is not None and f["lon"] is not None for f in frames):
        return "its telemetry has no GPS (ingest it with --telemetry)"
    if not any(f["gimbal_yaw"] is not None and f["gimbal_pitch"] is not None for f in frames):
        return "its telemetry has no gimbal angles"
    if telemetry["scale"] is None:
        return "its fit measured no metric scale (`wildlift fit` needs the SRT's altitude)"
    return None


def place_boxes(video: VideoExport, telemetry: dict[str, Any], *, attitude: str = "frame",
                scale_mode: str = "frame") -> dict[str, np.ndarray]:
    """The video's boxes on frames with GPS and gimbal: their rows in ``video``, ground
    longitude, latitude and altitude, heading and size in metres (``telemetry`` from
    `telemetry_of`; ``attitude`` and ``scale_mode`` as `export_gis`'s)."""
    from pyproj import Geod

    geod = Geod(ellps="WGS84")
    frames = telemetry["frames"]
    rows = np.array([i for i, f in enumerate(video.frames.tolist())
                     if _placeable(frames.get(f)) and f in video.cameras], dtype=np.int64)
    boxes = video.boxes[rows] if len(rows) else video.boxes[np.zeros(0, np.int64)]
    cues = [frames[int(video.frames[i])] for i in rows]
    cam2world = np.array([video.cameras[int(video.frames[i])].cam2world for i in rows]
                         ).reshape(len(rows), 4, 4)
    ypr = np.array([[c["gimbal_yaw"], c["gimbal_pitch"], c["gimbal_roll"] or 0.0]
                    for c in cues], dtype=float).reshape(len(rows), 3)
    per_frame = telemetry["frame_scale"] if scale_mode == "frame" else {}
    scale = np.array([per_frame.get(int(video.frames[i]), telemetry["scale"]) for i in rows],
                     dtype=float)
    offsets = offsets_enu(boxes.center, cam2world, ypr, scale, attitude=attitude)
    # The heading: the box's front axis, turned the same way as its centre.
    front = offsets_enu(boxes.center + boxes.rotation[:, :, 0], cam2world, ypr, scale,
                        attitude=attitude) - offsets
    drone_lon = np.array([c["lon"] for c in cues], dtype=float)
    drone_lat = np.array([c["lat"] for c in cues], dtype=float)
    azimuth = np.degrees(np.arctan2(offsets[:, 0], offsets[:, 1]))
    lon, lat, _ = geod.fwd(drone_lon, drone_lat, azimuth, np.hypot(offsets[:, 0],
                                                                    offsets[:, 1]))
    dims = boxes.dims * scale[:, None]
    return {"row": rows, "frame": video.frames[rows], "lon": np.asarray(lon, dtype=float),
            "lat": np.asarray(lat, dtype=float),
            "ground_alt": np.array([c["abs_alt"] for c in cues], dtype=float).reshape(-1)
            + offsets[:, 2] - dims[:, 2] / 2,
            "heading": bearing_deg(front[:, 0], front[:, 1]), "dims": dims,
            "range": np.linalg.norm(offsets, axis=1),
            "time": np.array([c["local_time"] for c in cues], dtype=object)}


def _number(value: Any, digits: int = 3) -> float | None:
    if value is None:
        return None
    value = float(value)
    return round(value, digits) if math.isfinite(value) else None


def _box_record(video: VideoExport, rows: dict[str, np.ndarray], extra: dict[str, Any],
                i: int, epsg: int, east: float, north: float) -> dict[str, Any]:
    row = int(rows["row"][i])
    track, frame = int(video.track_ids[row]), int(video.frames[row])
    camera = video.cameras[frame]
    coverage = extra["coverage"].get(track)
    return {
        "video_id": video.video_id, "track_id": track, "frame": frame,
        "source_frame": int(camera.source_frame), "t": _number(camera.t, 6),
        "local_time": rows["time"][i], "species": video.classes[row],
        "grade": coverage["grade"] if coverage else None,
        "viewpoint": extra["viewpoints"].get((track, frame)),
        "occlusion_pct": _number(video.occlusion_pct[row], 2),
        "heading_deg": _number(rows["heading"][i], 2),
        "length_m": _number(rows["dims"][i, 0]), "width_m": _number(rows["dims"][i, 1]),
        "height_m": _number(rows["dims"][i, 2]),
        "ground_alt_m": _number(rows["ground_alt"][i], 2),
        "source": video.sources[row], "reviewed": video.reviewed[row],
        "utm_epsg": epsg, "utm_e": _number(east), "utm_n": _number(north),
        "_lon": float(rows["lon"][i]), "_lat": float(rows["lat"][i])}


def position_sigma(range_m: np.ndarray) -> np.ndarray:
    """A placed box's position error (standard deviation, metres) at ``range_m`` from the
    drone: `SIGMA_FLOOR_M` plus `SIGMA_PER_RANGE` of the range (a frame's scale error
    stretches the range; its direction is good to a fraction of a degree)."""
    return SIGMA_FLOOR_M + SIGMA_PER_RANGE * np.asarray(range_m, dtype=float)


def _track_records(video: VideoExport, rows: dict[str, np.ndarray], extra: dict[str, Any],
                   east: np.ndarray, north: np.ndarray, epsg: int,
                   acceleration: float | None) -> list[dict[str, Any]]:
    out = []
    tracks = video.track_ids[rows["row"]]
    from_utm = _utm(epsg, inverse=True)
    for track in np.unique(tracks).tolist():
        mine = np.nonzero(tracks == track)[0]  # frame order: the rows are
        if len(mine) < 2:
            continue
        times = np.array([video.cameras[int(f)].t for f in rows["frame"][mine]])
        path = np.c_[east[mine], north[mine]]
        if acceleration is not None:
            path = smooth_path(times, path, position_sigma(rows["range"][mine]),
                               acceleration=acceleration)
        lon, lat = from_utm(path[:, 0], path[:, 1])
        duration = float(times[-1] - times[0])
        coverage = extra["coverage"].get(track)
        distance = path_length(path)
        out.append({
            "video_id": video.video_id, "track_id": int(track),
            "species": video.classes[int(rows["row"][mine[0]])],
            "grade": coverage["grade"] if coverage else None,
            "diversity": _number(coverage["diversity"]) if coverage else None,
            "n_boxes": len(mine), "first_frame": int(rows["frame"][mine[0]]),
            "last_frame": int(rows["frame"][mine[-1]]),
            "start_time": rows["time"][mine[0]], "end_time": rows["time"][mine[-1]],
            "duration_s": _number(duration), "distance_m": _number(distance, 2),
            "mean_speed_m_s": _number(distance / duration) if duration > 0 else None,
            "utm_epsg": epsg,
            "_coords": list(zip(np.asarray(lon).tolist(), np.asarray(lat).tolist(),
                                strict=True))})
    return out


def _drone_record(video_id: str, telemetry: dict[str, Any], to_utm) -> dict[str, Any]:
    cues = [f for _, f in sorted(telemetry["frames"].items())
            if f["lat"] is not None and f["lon"] is not None]
    lon = np.array([c["lon"] for c in cues], dtype=float)
    lat = np.array([c["lat"] for c in cues], dtype=float)
    alt = [c["abs_alt"] if c["abs_alt"] is not None else 0.0 for c in cues]
    east, north = to_utm(lon, lat)
    rel = [c["rel_alt"] for c in cues if c["rel_alt"] is not None]
    coords = list(zip(lon.tolist(), lat.tolist(), alt, strict=True))
    if len(coords) == 1:
        coords = coords * 2  # a hover of one fix: a line needs two points
    return {"video_id": video_id, "n_frames": len(cues),
            "start_time": cues[0]["local_time"], "end_time": cues[-1]["local_time"],
            "distance_m": _number(float(np.hypot(np.diff(east), np.diff(north)).sum()), 2),
            "min_rel_alt_m": _number(min(rel)) if rel else None,
            "max_rel_alt_m": _number(max(rel)) if rel else None, "_coords": coords}
