"""The Wildbook bulk import: its columns against Wildbook's importer, its media against the
views, and the bilateral completeness table."""

from __future__ import annotations

import csv
import dataclasses
import re
from pathlib import Path

import cv2
import pytest
from click.testing import CliRunner
from support.golden import golden_texts
from support.sim import fitted_store

from exporters.gis import export_gis
from exporters.source import load_export
from exporters.wildbook import BILATERAL, MEDIA, SHEET, export_wildbook
from wildlift import service as store_service
from wildlift.cli import main
from wildlift.errors import InputError
from wildlift.sim import simulate
from wildlift.viewpoint.bilateral import bilateral
from wildlift.viewpoint.service import compute_viewpoints

GOLDEN = Path(__file__).parent / "golden" / "wildbook"

# The field names WildMeOrg/Wildbook 10.9.5's bulk importer accepts that this export uses
# (src/main/java/org/ecocean/api/bulk/BulkValidator.java: FIELD_NAMES and the indexed
# prefixes Encounter.mediaAsset#, Encounter.mediaAsset#.keywords, Encounter.quality#), and
# those it requires (FIELD_NAMES_REQUIRED, and a year; the upload page also asks for
# Encounter.locationID).
WILDBOOK_FIELDS = {"Encounter.genus", "Encounter.specificEpithet", "Encounter.year",
                   "Encounter.month", "Encounter.day", "Encounter.hour", "Encounter.minutes",
                   "Encounter.decimalLatitude", "Encounter.decimalLongitude",
                   "Encounter.locationID", "Sighting.sightingID",
                   "Encounter.researcherComments"}
WILDBOOK_INDEXED = re.compile(
    r"^(Encounter\.mediaAsset\d+|Encounter\.mediaAsset\d+\.keywords|Encounter\.quality\d+)$")
REQUIRED = ("Encounter.genus", "Encounter.specificEpithet", "Encounter.year")
# src/main/java/org/ecocean/Annotation.java, VALID_VIEWPOINTS (the 5 x 8 grid).
RING = ("front", "frontright", "right", "backright", "back", "backleft", "left", "frontleft")
VALID_VIEWPOINTS = {"up", "down", *RING, *(f"up{s}" for s in RING),
                    *(f"down{s}" for s in RING)}


def read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or ()), list(reader)


@pytest.fixture(scope="module")
def export(survey, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wildbook") / "wb"
    result = CliRunner().invoke(main, ["export", "wildbook", "--store", str(survey.store),
                                       str(out), "--per-face", "2", "--location-id", "Mpala"])
    assert result.exit_code == 0, result.output
    assert "bilateral:" in result.output and "Equus quagga" in result.output
    return out


def test_every_column_is_one_wildbooks_importer_reads(export):
    header, rows = read_csv(export / SHEET)
    assert all(c in WILDBOOK_FIELDS or WILDBOOK_INDEXED.match(c) for c in header), header
    for row in rows:
        assert all(row[c] for c in REQUIRED)
        assert row["Encounter.locationID"] == "Mpala"
        assert row["Sighting.sightingID"] == "herd"
        assert -90 <= float(row["Encounter.decimalLatitude"]) <= 90


def test_one_encounter_per_exported_track(export, survey):
    _, rows = read_csv(export / SHEET)
    data = load_export(survey.store)
    tracks = sorted({int(t) for t in data.videos[0].track_ids})
    assert [int(re.search(r"track (\d+)", r["Encounter.researcherComments"])[1])
            for r in rows] == tracks


def test_media_are_the_exemplars_with_their_viewpoints(export, survey):
    header, rows = read_csv(export / SHEET)
    _, media = read_csv(export / MEDIA)
    by_file = {m["file"]: m for m in media}
    with store_service.open_for_reading(survey.store) as opened:
        exemplars = {(r["track_id"], r["face"], r["frame"]): r for r in opened.query(
            "SELECT track_id, face, frame, rank, q FROM exemplars").to_pylist()}
        views = {(r["track_id"], r["frame"]): r["wildbook"] for r in opened.query(
            "SELECT track_id, frame, wildbook FROM frame_viewpoints").to_pylist()}
    named = set()
    for row in rows:
        for column in header:
            if not re.fullmatch(r"Encounter\.mediaAsset\d+", column) or not row[column]:
                continue
            name = row[column]
            named.add(name)
            m = by_file[name]
            key = (int(m["track_id"]), m["face"], int(m["frame"]))
            assert key in exemplars and int(m["rank"]) <= 2
            assert float(row[column.replace("mediaAsset", "quality")]) == pytest.approx(
                exemplars[key]["q"], abs=1e-4)
            keywords = row[f"{column}.keywords"].split("_")  # Wildbook splits on "_"
            assert keywords[0] == m["viewpoint"] == views[key[0], key[2]]
            assert keywords[0] in VALID_VIEWPOINTS
            image = cv2.imread(str(export / "media" / name))
            x1, y1, x2, y2 = (int(m[k]) for k in ("x1", "y1", "x2", "y2"))
            assert image.shape[:2] == (y2 - y1, x2 - x1)
    assert named == {p.name for p in (export / "media").iterdir()} == set(by_file)


def test_the_bilateral_table_is_the_views(export, survey):
    _, rows = read_csv(export / BILATERAL)
    with store_service.open_for_reading(survey.store) as opened:
        best = {(r["track_id"], r["face"]): r["grade"] for r in opened.query(
            "SELECT track_id, face, min(grade) AS grade FROM face_visibility WHERE face IN "
            "('left', 'right') GROUP BY ALL").to_pylist()}  # 'A' < 'B' < 'C' < 'F'
    tracks = sorted({t for t, _ in best})
    assert [(int(r["track_id"]), r["left_grade"], r["right_grade"]) for r in rows] == [
        (t, best[t, "left"], best[t, "right"]) for t in tracks]
    assert [r["complete"] == "yes" for r in rows] == [b.complete for b in
                                                      bilateral(survey.store)]
    for r in rows:
        assert (r["complete"] == "yes") == (
            r["left_grade"] in ("A", "B") and r["right_grade"] in ("A", "B"))
        for side in ("left", "right"):
            assert bool(r[f"{side}_suggestion"]) == (r[f"{side}_grade"] not in ("A", "B"))


def test_positions_are_the_maps(export, survey, tmp_path):
    export_gis(load_export(survey.store), tmp_path / "map", survey.store)
    points = {(r["track_id"], r["frame"]): r for r in __import__("geopandas").read_parquet(
        tmp_path / "map" / "boxes.parquet").to_dict("records")}
    _, rows = read_csv(export / SHEET)
    for row in rows:
        track = int(re.search(r"track (\d+)", row["Encounter.researcherComments"])[1])
        first = min(f for t, f in points if t == track)
        point = points[track, first]["geometry"]
        assert float(row["Encounter.decimalLatitude"]) == pytest.approx(point.y, abs=1e-6)
        assert float(row["Encounter.decimalLongitude"]) == pytest.approx(point.x, abs=1e-6)


def test_the_export_is_deterministic(export, survey, tmp_path):
    again = CliRunner().invoke(main, ["export", "wildbook", "--store", str(survey.store),
                                      str(tmp_path / "again"), "--per-face", "2",
                                      "--location-id", "Mpala"])
    assert again.exit_code == 0, again.output
    names = [SHEET, MEDIA, BILATERAL] + [f"media/{p.name}" for p in (export / "media").iterdir()]
    for name in names:
        assert (tmp_path / "again" / name).read_bytes() == (export / name).read_bytes(), name
    assert len(list((tmp_path / "again" / "media").iterdir())) == len(names) - 3


def test_where_keeps_only_the_selected_frames(survey, tmp_path):
    where = "fv.face = 'left' AND fv.grade = 'A'"
    out = tmp_path / "left-a"
    result = CliRunner().invoke(main, ["export", "wildbook", "--store", str(survey.store),
                                       str(out), "--where", where])
    assert result.exit_code == 0, result.output
    with store_service.open_for_reading(survey.store) as opened:
        chosen = {(r["track_id"], r["frame"]) for r in opened.query(
            "SELECT track_id, frame FROM face_visibility WHERE face = 'left' AND "
            "grade = 'A'").to_pylist()}
    _, media = read_csv(out / MEDIA)
    assert media and all((int(m["track_id"]), int(m["frame"])) in chosen for m in media)
    _, rows = read_csv(out / BILATERAL)
    assert all(r["left_grade"] == "A" for r in rows)  # the selection's frames only


def test_golden_headers(export):
    lines = {name: (export / name).read_text().splitlines(keepends=True)[0]
             for name in (MEDIA, BILATERAL)}
    assert golden_texts(GOLDEN, lines) == lines


@pytest.mark.parametrize(("args", "message"), [
    (["--taxon", "zebra"], 'expected SPECIES="Genus epithet"'),
    (["--taxon", "zebra=equus"], 'expected SPECIES="Genus epithet"'),
    (["--date", "31/01/2024"], "expected a date like 2024-01-31"),
    (["--per-face", "0"], "must be at least 1"),
])
def test_wrong_options_are_one_line_and_write_nothing(survey, tmp_path, args, message):
    out = tmp_path / "wb"
    result = CliRunner().invoke(main, ["export", "wildbook", "--store", str(survey.store),
                                       str(out), *args])
    assert result.exit_code != 0 and message in result.output
    assert result.output.count("\n") == 1, result.output
    assert not out.exists()


@pytest.fixture(scope="module")
def unclocked(tmp_path_factory) -> Path:
    """Two zebras whose SRT lost its date lines: GPS and gimbal, no clock."""
    work = tmp_path_factory.mktemp("unclocked")
    flight, store = work / "flight", work / "store"
    simulate(flight, "zebra-crossing", 0, frames=12, size=(320, 180))
    srt = flight / "video.SRT"
    srt.write_text(re.sub(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\.\d+\n", "", srt.read_text(),
                          flags=re.M))
    fitted_store(flight, store, "cross")
    compute_viewpoints(store, "cross")
    return store


def test_a_video_without_a_clock_needs_a_date(unclocked, tmp_path):
    out = tmp_path / "wb"
    runner = CliRunner()
    refused = runner.invoke(main, ["export", "wildbook", "--store", str(unclocked), str(out)])
    assert refused.exit_code != 0 and "pass --date" in refused.output
    assert refused.output.count("\n") == 1 and not out.exists()
    result = runner.invoke(main, ["export", "wildbook", "--store", str(unclocked), str(out),
                                  "--date", "2024-01-31T14:05"])
    assert result.exit_code == 0, result.output
    _, rows = read_csv(out / SHEET)
    assert [(r["Encounter.year"], r["Encounter.month"], r["Encounter.day"],
             r["Encounter.hour"], r["Encounter.minutes"]) for r in rows] == [
        ("2024", "1", "31", "14", "5")] * len(rows)
    assert rows[0]["Encounter.genus"] == "Equus"
    assert rows[0]["Encounter.decimalLatitude"]  # the map places it: GPS and a scale


def test_a_moved_video_is_refused_before_anything_is_written(survey, tmp_path):
    data = load_export(survey.store)
    moved = dataclasses.replace(data, videos=[dataclasses.replace(
        data.videos[0], path=tmp_path / "elsewhere.mp4")])
    with pytest.raises(InputError, match="has moved; nothing was written"):
        export_wildbook(moved, tmp_path / "wb", survey.store)
    assert not (tmp_path / "wb").exists()


def test_a_species_without_a_binomial_is_refused(unclocked, tmp_path):
    data = load_export(unclocked)
    data.videos[0].classes[:] = ["warthog"] * len(data.videos[0].classes)
    with pytest.raises(InputError, match='--taxon warthog="Genus epithet"'):
        export_wildbook(data, tmp_path / "wb", unclocked,
                        date=__import__("datetime").datetime(2024, 1, 31))
    assert not (tmp_path / "wb").exists()
    result = export_wildbook(data, tmp_path / "wb", unclocked, taxa={
        "warthog": ("Phacochoerus", "africanus")},
        date=__import__("datetime").datetime(2024, 1, 31))
    assert result.taxa == {"warthog": ("Phacochoerus", "africanus")}


def test_without_a_scale_positions_are_the_drones(survey):
    from exporters.gis import telemetry_of
    from exporters.wildbook import encounter_positions
    from wildlift.session import Session

    video = load_export(survey.store).videos[0]
    telemetry = telemetry_of(Session.open(survey.store), video.video_id)
    assert encounter_positions(video, telemetry)[0] == "animal"
    source, where = encounter_positions(video, {**telemetry, "scale": None})
    cue = telemetry["frames"][int(video.frames[0])]
    assert source == "drone" and where[0] == (cue["lat"], cue["lon"])
    no_gps = {f: {**c, "lat": None, "lon": None} for f, c in telemetry["frames"].items()}
    assert encounter_positions(video, {**telemetry, "frames": no_gps}) == ("none", {})
