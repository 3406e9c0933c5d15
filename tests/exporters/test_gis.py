"""The GIS layers, read back by GDAL (pyogrio), geopandas and pyarrow, and placed against
the simulator's truth in metres."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import geopandas as gpd
import numpy as np
import pyarrow.parquet as pq
import pyogrio
import pytest
from click.testing import CliRunner
from pyproj import CRS, Transformer
from support.sim import fitted_store

from exporters.gis import GEOPACKAGE, LAYERS, export_gis, utm_epsg
from exporters.source import load_export
from wildlift import service as store_service
from wildlift.cli import main
from wildlift.eval.georef import score_map, score_track_lines
from wildlift.sim import simulate


@pytest.fixture(scope="module")
def layers(survey, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("gis") / "map"
    result = CliRunner().invoke(main, ["export", "gis", "--store", str(survey.store), str(out)])
    assert result.exit_code == 0, result.output
    assert "UTM EPSG:32637" in result.output
    return out


def test_the_geopackage_has_three_layers_gdal_reads(layers):
    found = {name: kind for name, kind in pyogrio.list_layers(layers / GEOPACKAGE)}
    assert found == {"boxes": "Point", "tracks": "LineString", "drone": "LineString Z"}
    for layer in LAYERS:
        info = pyogrio.read_info(layers / GEOPACKAGE, layer=layer)
        assert CRS.from_user_input(info["crs"]).to_epsg() == 4326
        assert info["features"] > 0


def test_geoparquet_holds_what_the_geopackage_holds(layers):
    for layer in LAYERS:
        package = gpd.read_file(layers / GEOPACKAGE, layer=layer)
        parquet = gpd.read_parquet(layers / f"{layer}.parquet")
        assert parquet.crs.to_epsg() == 4326
        assert list(package.columns) == list(parquet.columns)
        assert package.geometry.geom_equals_exact(parquet.geometry, tolerance=1e-9).all()
        # GeoParquet's own metadata, as its spec writes it.
        geo = json.loads(pq.read_schema(layers / f"{layer}.parquet").metadata[b"geo"])
        assert geo["primary_column"] == "geometry"
        assert geo["columns"]["geometry"]["encoding"] == "WKB"


def test_every_box_is_a_point_with_its_attributes(layers, survey):
    boxes = gpd.read_file(layers / GEOPACKAGE, layer="boxes")
    data = load_export(survey.store)
    video = data.videos[0]
    assert len(boxes) == len(video.frames)  # every frame has GPS and gimbal
    assert set(boxes["species"]) <= set(video.classes)
    assert set(boxes["grade"].dropna()) <= {"A", "B", "C", "F"}
    assert boxes["grade"].notna().all() and boxes["viewpoint"].notna().all()
    assert ((boxes["heading_deg"] >= 0) & (boxes["heading_deg"] < 360)).all()
    assert (boxes["length_m"] > 0).all() and boxes["local_time"].notna().all()
    rejected = survey.rejected
    assert not ((boxes["track_id"] == rejected[0]) & (boxes["frame"] == rejected[1])).any()
    # The UTM columns are the point in the zone they name.
    to_utm = Transformer.from_crs(4326, int(boxes["utm_epsg"].iloc[0]), always_xy=True)
    east, north = to_utm.transform(boxes.geometry.x, boxes.geometry.y)
    np.testing.assert_allclose(boxes["utm_e"], east, atol=2e-3)
    np.testing.assert_allclose(boxes["utm_n"], north, atol=2e-3)


def test_tracks_follow_their_boxes_in_frame_order(layers, survey, tmp_path):
    boxes = gpd.read_file(layers / GEOPACKAGE, layer="boxes")
    tracks = gpd.read_file(layers / GEOPACKAGE, layer="tracks")
    raw = export_gis(load_export(survey.store), tmp_path / "raw", survey.store,
                     smoothing=False)
    unsmoothed = gpd.read_file(raw.out_dir / GEOPACKAGE, layer="tracks")
    to_utm = Transformer.from_crs(4326, int(tracks["utm_epsg"].iloc[0]), always_xy=True)
    for track, plain in zip(tracks.itertuples(), unsmoothed.itertuples(), strict=True):
        mine = boxes[boxes["track_id"] == track.track_id].sort_values("frame")
        assert (track.n_boxes, track.first_frame, track.last_frame) == (
            len(mine), mine["frame"].min(), mine["frame"].max())
        # Unsmoothed, the line runs through the boxes; smoothed, it has a vertex at each
        # and is no longer.
        np.testing.assert_allclose(np.asarray(plain.geometry.coords),
                                   np.c_[mine.geometry.x, mine.geometry.y], atol=1e-9)
        line = np.asarray(track.geometry.coords)
        assert len(line) == len(mine)
        east, north = to_utm.transform(line[:, 0], line[:, 1])
        assert track.distance_m == pytest.approx(
            np.hypot(np.diff(east), np.diff(north)).sum(), abs=0.02)
        assert track.distance_m <= plain.distance_m + 1e-6


def test_the_drone_path_is_the_telemetry(layers, survey):
    drone = gpd.read_file(layers / GEOPACKAGE, layer="drone")
    with store_service.open_for_reading(survey.store) as opened:
        cues = opened.query("SELECT lon, lat, abs_alt FROM frames ORDER BY frame").to_pylist()
    line = np.asarray(drone.geometry.iloc[0].coords)
    np.testing.assert_allclose(line, [[c["lon"], c["lat"], c["abs_alt"]] for c in cues])


def test_a_selection_of_single_boxes_has_an_empty_tracks_layer(survey, tmp_path):
    out = tmp_path / "one-frame"
    result = CliRunner().invoke(main, ["export", "gis", "--store", str(survey.store), str(out),
                                       "--where", "b.frame = 3"])
    assert result.exit_code == 0, result.output
    assert "0 tracks" in result.output
    found = {name: kind for name, kind in pyogrio.list_layers(out / GEOPACKAGE)}
    assert found["tracks"] == "LineString"
    tracks = gpd.read_file(out / GEOPACKAGE, layer="tracks")
    assert tracks.empty and {"track_id", "distance_m", "grade"} <= set(tracks.columns)
    assert (gpd.read_file(out / GEOPACKAGE, layer="boxes")["frame"] == 3).all()


@pytest.fixture(scope="module")
def crossing(tmp_path_factory):
    """A realistic reconstruction of two zebras under a fly-over, fitted: 80 frames, 11 s,
    enough for a track's path to show through its jitter."""
    work = tmp_path_factory.mktemp("gis-truth")
    flight, store = work / "flight", work / "store"
    simulate(flight, "zebra-crossing", 3, frames=80, size=(400, 224))
    fitted_store(flight, store, "cross")
    return flight, store


def test_boxes_land_within_metres_of_the_true_animals(crossing, tmp_path):
    flight, store = crossing
    export_gis(load_export(store), tmp_path / "map", store)
    scores = score_map(tmp_path / "map" / "boxes.parquet", store, "cross", flight)
    summary = scores.summary()
    assert summary["n"] > 150 and scores.unmatched == 0
    # The drone flies 20-40 m away; the realistic reconstruction's scale wanders by a few
    # per cent from frame to frame (docs/architecture.md §6.10).
    assert summary["median_m"] < 1.0 and summary["p90_m"] < 2.5


def test_smoothed_tracks_are_about_as_long_as_the_true_paths(crossing, tmp_path):
    flight, store = crossing
    data = load_export(store)
    ratios = {}
    for smoothing in (True, False):
        out = tmp_path / str(smoothing)
        export_gis(data, out, store, smoothing=smoothing)
        ratios[smoothing] = score_track_lines(out, store, "cross", flight).length_ratio
    # A metre of jitter a frame makes the raw line several times too long.
    assert np.median(ratios[False]) > 1.5
    assert 0.6 < np.median(ratios[True]) < 1.4


def test_each_frames_scale_places_better_than_the_videos(crossing, tmp_path):
    flight, store = crossing
    data = load_export(store)
    medians = {}
    for scale in ("frame", "video"):
        export_gis(data, tmp_path / scale, store, scale=scale)
        medians[scale] = score_map(tmp_path / scale / "boxes.parquet", store, "cross",
                                   flight).summary()["median_m"]
    assert medians["frame"] < medians["video"]


def test_a_store_without_gps_is_refused_in_one_line(tmp_path):
    flight, store = tmp_path / "flight", tmp_path / "store"
    simulate(flight, "rhino-solo", 0, frames=10, size=(240, 136))
    fitted_store(flight, store, "nogps", telemetry=False)
    head = _head(store)
    out = tmp_path / "map"
    result = CliRunner().invoke(main, ["export", "gis", "--store", str(store), str(out)])
    assert result.exit_code != 0
    assert result.output.count("\n") == 1, result.output
    assert "nogps: its telemetry has no GPS" in result.output
    assert not out.exists()
    assert _head(store) == head


def _head(store: Path) -> int:
    with store_service.open_for_reading(store) as opened:
        return opened.head_position()


def test_videos_that_cannot_be_placed_are_named(tmp_path, survey):
    data = load_export(survey.store)
    stranger = dataclasses.replace(data.videos[0], video_id="elsewhere")
    both = dataclasses.replace(data, videos=[data.videos[0], stranger])
    result = export_gis(both, tmp_path / "map", survey.store)
    assert result.n_videos == 1 and "elsewhere" in result.left_out


@pytest.mark.parametrize(("lon", "lat", "epsg"), [
    (36.904, 0.0295, 32637),   # the simulator's home, just north of the equator
    (36.8, -1.29, 32737),      # Nairobi
    (5.0, 60.0, 32632),        # south-west Norway: zone 32V is widened west to 3 E
    (10.0, 78.0, 32633),       # Svalbard: zone 33X spans 9-21 E
    (-122.4, 37.8, 32610),
    (180.0, -10.0, 32760),
])
def test_utm_zone(lon, lat, epsg):
    assert utm_epsg(lon, lat) == epsg


@pytest.mark.parametrize("lon", np.linspace(-177.0, 177.0, 13).tolist())
@pytest.mark.parametrize("lat", [-45.0, -0.5, 0.5, 30.0])
def test_utm_zone_is_the_one_proj_places_the_point_in(lon, lat):
    """Away from the exceptions the zone is one whose EPSG area of use holds the point."""
    from pyproj.aoi import AreaOfInterest
    from pyproj.database import query_utm_crs_info

    found = {int(c.code) for c in query_utm_crs_info(
        datum_name="WGS 84", area_of_interest=AreaOfInterest(lon, lat, lon, lat))}
    assert utm_epsg(lon, lat) in found


def test_without_geopandas_the_export_says_what_to_install(survey, tmp_path, monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "geopandas", None)
    result = CliRunner().invoke(main, ["export", "gis", "--store", str(survey.store),
                                       str(tmp_path / "map")])
    assert result.exit_code != 0 and "pip install 'wildlift[gis]'" in result.output
    assert result.output.count("\n") == 1 and not (tmp_path / "map").exists()
