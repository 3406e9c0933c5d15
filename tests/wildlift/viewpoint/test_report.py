"""The viewpoint report as its reader sees it: the terms defined with the run's own
thresholds, where to fly next, each exemplar frame drawn once, the timeline explained,
titles that name the animal; and the same pictures whether drawn here or by workers.

One simulated mixed herd (four species) runs through the pipeline with thresholds that
are not the defaults, so a page that printed today's defaults would fail."""

from __future__ import annotations

import json
import math
import re

import lxml.html
import pytest
from support.sim import fitted_store

from wildlift import service as store_service
from wildlift.errors import InputError
from wildlift.sim import simulate
from wildlift.viewpoint import plots, report
from wildlift.viewpoint.service import compute_viewpoints, settings_from_options

OVERRIDES = ("grades.covered_q=0.55", "grades.never_seen_q=0.25",
             "grades.frame_q=[0.65,0.5,0.35]", "grades.frame_occlusion=[12,30,60]",
             "grades.hard_to_photograph=0.45")


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("viewpoint-report")
    simulate(root / "flight", "mixed", 0, frames=30, size=(320, 180))
    fitted_store(root / "flight", root / "store", "v")
    settings = settings_from_options(exemplars=4, min_separation=3, overrides=OVERRIDES)
    compute_viewpoints(root / "store", "v", settings)
    return root / "store"


@pytest.fixture(scope="module")
def drawn(store, tmp_path_factory):
    """The report drawn in this process, and every picture call it made."""
    calls: dict[str, list[dict]] = {}

    def spying(name):
        draw = getattr(plots, name)

        def spy(out, **kwargs):
            calls.setdefault(name, []).append({"out": out, **kwargs})
            return draw(out, **kwargs)
        return spy

    with pytest.MonkeyPatch.context() as patch:
        for name in ("filmstrip", "quality_heatmap", "unfolded_box", "coverage_pie",
                     "occlusion_heatmap"):
            patch.setattr(plots, name, spying(name))
        out = tmp_path_factory.mktemp("report") / "site"
        index = report.write_report(store, "v", out, workers=1)
    return index, lxml.html.fromstring(index.read_text(encoding="utf-8")), calls


def _query(store, sql: str, params=()) -> list[dict]:
    with store_service.open_for_reading(store) as opened:
        return opened.query(sql, list(params)).to_pylist()


def _text(element) -> str:
    return " ".join(element.text_content().split())


def _terms(page) -> dict[str, str]:
    return {_text(dt): _text(dt.getnext()) for dt in page.xpath('//dl[@class="terms"]/dt')}


def _rows(table) -> list[dict[str, str]]:
    header = [_text(th) for th in table.xpath("./tr[1]/th")]
    return [dict(zip(header, (_text(td) for td in tr.xpath("./td")), strict=True))
            for tr in table.xpath("./tr[position() > 1]")]


# ----------------------------------------------------------------------------- the words


@pytest.mark.slow
def test_the_page_defines_q_e_and_diversity_with_the_thresholds_the_run_used(drawn):
    _, page, _ = drawn
    terms = _terms(page)
    assert {"Quality Q", "Effective visibility E", "Diversity", "Grade of a face in a frame",
            "Grade of a track", "Covered, never seen"} <= set(terms)
    assert "Q = (V + A + D + R) / 4" in terms["Quality Q"]
    assert "1 once it covers 2 % of the image" in terms["Quality Q"]  # area_reference 0.02
    assert "E = V (1 - O / 100)" in terms["Effective visibility E"]
    assert "Shannon entropy" in terms["Diversity"] and "ln 5" in terms["Diversity"]
    # The run's own thresholds (OVERRIDES), not today's defaults.
    grade = terms["Grade of a face in a frame"]
    for least, most in ((0.65, 12), (0.5, 30), (0.35, 60)):
        assert f"Q at least {least:g} and at most {most:g} % of the face hidden" in grade
    assert "Q of 0.55 or more" in terms["Covered, never seen"]
    assert "no frame reaches Q 0.25" in terms["Covered, never seen"]
    assert "A: at least 5 of the 5 faces covered" in terms["Grade of a track"]
    assert "under 0.45" in terms["Hard to photograph"]
    assert "Up to 4 frames per face" in terms["Exemplars (the filmstrip)"]
    assert "at least 3 frames apart" in terms["Exemplars (the filmstrip)"]
    angle = math.degrees(math.acos(0.1))
    assert f"under {angle:.0f}°" in terms["Visible"]


@pytest.mark.slow
def test_the_terms_name_the_run_they_come_from(store, drawn):
    _, page, _ = drawn
    (run,) = _query(store, "SELECT run_id, as_of_position FROM viewpoint_runs")
    (intro,) = page.xpath('//section[@id="terms"]/p[1]')
    assert run["run_id"] in _text(intro)
    assert f"log position {run['as_of_position']}" in _text(intro)


@pytest.mark.slow
def test_where_to_fly_next_lists_every_suggestion_readably(store, drawn):
    _, page, _ = drawn
    rows = _query(store, "SELECT * FROM viewpoint_suggestions WHERE video_id = 'v'")
    assert rows, "the flight should leave some face uncovered"
    classes = {t["track_id"]: t["class"] for t in _query(store, "SELECT * FROM tracklets")}
    (table,) = page.xpath('//section[@id="suggestions"]//table[@class="suggestions"]')
    shown = _rows(table)
    assert sorted((int(r["track"]), r["face to capture"]) for r in shown) == sorted(
        (s["track_id"], s["face"]) for s in rows)
    by_key = {(int(r["track"]), r["face to capture"]): r for r in shown}
    for s in rows:
        r = by_key[s["track_id"], s["face"]]
        assert r["class"] == classes[s["track_id"]]
        assert r["why"].startswith("never seen" if s["reason"] == "never_seen"
                                   else "seen, never well")
        if s["azimuth_deg"] is None:
            assert r["camera, on the animal"].startswith("straight above")
        else:
            (azimuth,) = re.findall(r"azimuth ([+-]?\d+)°", r["camera, on the animal"])
            assert (int(azimuth) - s["azimuth_deg"]) % 360 == pytest.approx(0.0, abs=0.5)
            assert f"{s['elevation_deg']:.0f}° up" in r["camera, on the animal"]
        if s["bearing_deg"] is not None:  # the simulator's SRT has the gimbal yaw
            assert f"{s['bearing_deg']:.0f}° (" in r["camera, by the compass"]
            assert f"{s['elevation_world_deg']:.0f}° above the horizon" in r[
                "camera, by the compass"]
        assert r["animal's heading at"] == f"frame {s['frame']}"
    assert any(s["bearing_deg"] is not None for s in rows)
    # And each track's own section repeats its rows.
    for track in {s["track_id"] for s in rows}:
        (own,) = page.xpath(f'//section[@id="track-{track}"]//table[@class="suggestions"]')
        assert sorted(r["face to capture"] for r in _rows(own)) == sorted(
            s["face"] for s in rows if s["track_id"] == track)


# ----------------------------------------------------------------------------- the pictures


@pytest.mark.slow
def test_no_exemplar_frame_is_drawn_under_two_faces(store, drawn):
    _, _, calls = drawn
    listed = _query(store, "SELECT track_id, frame, list(face) AS faces FROM exemplars "
                           "GROUP BY ALL HAVING count(*) > 1")
    assert listed, "the flight should have frames that are exemplars of several faces"
    films = {int(c["out"].name.split("-")[1]): c for c in calls["filmstrip"]}
    for track, call in films.items():
        frames = [f for row in call["exemplars"].values() for f, _, _ in row]
        assert len(frames) == len(set(frames)), track
    for row in listed:
        call = films[row["track_id"]]
        (home,) = [f for f, items in call["exemplars"].items()
                   if row["frame"] in [fr for fr, _, _ in items]]
        for face in set(row["faces"]) - {home}:
            assert (row["frame"], home) in [(fr, under) for fr, _, under
                                            in call["elsewhere"][face]]


@pytest.mark.slow
def test_each_shared_frame_is_drawn_under_the_face_it_shows_best(store, drawn):
    _, _, calls = drawn
    scores = {(r["track_id"], r["face"], r["frame"]): r["q"] * (1 - (r["occlusion_pct"] or 0)
                                                                / 100)
              for r in _query(store, "SELECT * FROM face_visibility")}
    for call in calls["filmstrip"]:
        track = int(call["out"].name.split("-")[1])
        for face, items in call["exemplars"].items():
            for frame, _, _ in items:
                for other, refs in call["elsewhere"].items():
                    if (frame, face) in [(fr, under) for fr, _, under in refs]:
                        assert scores[track, face, frame] >= scores[track, other, frame]


def test_place_exemplars_keeps_rank_order_and_breaks_ties_by_face_order():
    shown, elsewhere = report.place_exemplars(
        {"front": [7, 3], "left": [3, 9, 7], "top": [7]},
        {("front", 7): 0.5, ("front", 3): 0.4, ("left", 3): 0.6, ("left", 9): 0.2,
         ("left", 7): 0.5, ("top", 7): 0.5})
    assert shown == {"front": [7], "left": [3, 9], "top": []}
    assert elsewhere == {"front": [(3, "left")], "left": [(7, "front")], "top": [(7, "front")]}


@pytest.mark.slow
def test_the_timeline_is_explained_in_the_page_and_the_picture(drawn):
    _, page, calls = drawn
    for section in page.xpath('//section[starts-with(@id, "track-")]'):
        caption = _text(section.xpath('./p[@class="caption"]')[0])
        assert "under it, the face seen best in each frame" in caption
    texts = [t.get_text() for t in plots._filmstrip_figure(
        **{k: v for k, v in calls["filmstrip"][0].items() if k != "out"}).texts]
    assert plots.TIMELINE_CAPTION in texts


@pytest.mark.slow
def test_titles_name_the_track_its_class_and_the_video(store, drawn):
    _, page, calls = drawn
    classes = {t["track_id"]: t["class"] for t in _query(store, "SELECT * FROM tracklets")}
    tracks = [r["track_id"] for r in _query(store, "SELECT track_id FROM coverage ORDER BY 1")]
    headings = [_text(h) for h in page.xpath('//section[starts-with(@id, "track-")]/h2')]
    assert headings == [f"Track {t} · {classes[t]}" for t in tracks]
    assert _text(page.xpath("//h1")[0]) == "WildLIFT-V viewpoint report: video v"
    for kind in ("filmstrip", "quality_heatmap", "unfolded_box", "coverage_pie"):
        titles = {int(c["out"].name.split("-")[1]): c["title"] for c in calls[kind]}
        assert sorted(titles) == tracks, kind
        for t in tracks:
            assert titles[t].split("\n")[0] == f"Track {t} · {classes[t]} · video v", kind
    (occ,) = calls["occlusion_heatmap"]
    assert occ["track_labels"] == [f"Track {t} · {classes[t]}" for t in tracks]


@pytest.mark.slow
def test_every_picture_is_on_the_page_as_png_and_pdf(store, drawn):
    index, page, _ = drawn
    tracks = [r["track_id"] for r in _query(store, "SELECT track_id FROM coverage")]
    shown = set(page.xpath("//img/@src"))
    linked = set(page.xpath("//a/@href"))
    for stem in ["occlusion", *(f"track-{t}-{kind}" for t in tracks
                                for kind in ("filmstrip", "quality", "box", "coverage"))]:
        assert f"{stem}.png" in shown and f"{stem}.pdf" in linked
        assert (index.parent / f"{stem}.pdf").read_bytes().startswith(b"%PDF")


@pytest.mark.slow
def test_workers_draw_the_same_bytes_as_this_process(store, drawn, tmp_path):
    index, _, _ = drawn
    other = report.write_report(store, "v", tmp_path / "site", workers=2)
    here = sorted(p.name for p in index.parent.iterdir())
    assert sorted(p.name for p in other.parent.iterdir()) == here
    for name in here:
        assert (other.parent / name).read_bytes() == (index.parent / name).read_bytes(), name


@pytest.mark.slow
def test_a_video_without_a_run_is_refused_before_any_worker_starts(store, tmp_path):
    with pytest.raises(InputError, match="no viewpoint run"):
        report.write_report(store, "nope", tmp_path / "site", workers=2)
    assert not (tmp_path / "site").exists()


def test_the_settings_are_read_as_the_run_recorded_them_or_refused():
    recorded = settings_from_options(min_separation=3, overrides=OVERRIDES)
    assert report._recorded_settings(json.dumps(recorded.to_json())) == recorded
    partial = recorded.to_json()
    del partial["grades"]["covered_q"]
    with pytest.raises(InputError, match="recorded no grades covered_q"):
        report._recorded_settings(json.dumps(partial))
