"""`wildlift demo` through click's runner on a small scene: it writes every output under
one folder, prints answers equal to the store's own, says what to try next, opens the
annotation tool when asked, and refuses a non-empty folder in one line."""

from __future__ import annotations

import html
import re
from pathlib import Path

import geopandas as gpd
import pytest
from click.testing import CliRunner

from exporters.demo import QUERIES, cell_text, demo_command, next_commands
from wildlift.cli import app_commands
from wildlift.service import open_for_reading
from wildlift.viewpoint.bilateral import bilateral

SCENARIO, FRAMES, SIZE = "zebra-crossing", "12", "320x180"
BAR = r"\s*[│|]\s*"


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    """One demo run with --open, the annotation tool replaced by a recorder."""
    out = tmp_path_factory.mktemp("demo") / "out"
    opened: list[dict] = []
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(app_commands.annotate, "callback", lambda **kw: opened.append(kw))
        result = CliRunner().invoke(
            demo_command, ["--out", str(out), "--scenario", SCENARIO, "--frames", FRAMES,
                           "--size", SIZE, "--open"], env={"COLUMNS": "200"})
    assert result.exit_code == 0, (result.output, result.exception)
    return out, result, opened


def _query(store: Path, sql: str) -> list[dict]:
    with open_for_reading(store) as opened:
        return opened.query(sql).to_pylist()


@pytest.mark.slow
def test_every_output_lands_under_the_folder(ran):
    out, _, _ = ran
    assert (out / "store" / "store.json").is_file()
    assert (out / "flight" / "video.mp4").is_file()
    labels = list((out / "kitti" / "training" / "label_2").glob("*.txt"))
    assert labels and any(p.read_text().strip() for p in labels)
    assert list((out / "omni3d").glob("*.json"))
    assert (out / "catalog" / "catalog.duckdb").is_file()
    assert (out / "replay.rrd").stat().st_size > 0
    assert sorted(p.name for p in out.iterdir()) == [
        "catalog", "flight", "kitti", "map", "omni3d", "replay.rrd", "report", "store"]


@pytest.mark.slow
def test_the_map_and_the_bilateral_completeness(ran):
    out, result, _ = ran
    tracks = gpd.read_file(out / "map" / "wildlift.gpkg", layer="tracks")
    assert len(tracks) == len(_query(out / "store", "SELECT * FROM coverage"))
    assert "Bilateral completeness" in result.stdout
    for b in bilateral(out / "store"):
        assert b.line() in " ".join(result.stdout.split())


@pytest.mark.slow
def test_the_report_opens_with_the_tracking_and_coverage_summaries(ran):
    out, _, _ = ran
    index = out / "report" / SCENARIO / "index.html"
    page = index.read_text(encoding="utf-8")
    store = out / "store"
    tracklets = _query(store, "SELECT track_id, n_reidentified FROM tracklets ORDER BY 1")
    coverage = _query(store, "SELECT track_id, grade, never_seen FROM coverage ORDER BY 1")
    sources = _query(store, "SELECT source, count(*) AS n FROM boxes GROUP BY 1 ORDER BY 1")
    # The summaries come first, before any picture.
    assert page.index("Tracking summary") < page.index("Coverage per track") < page.index(
        "<img")
    assert f'<th scope="row">tracks</th><td class="n">{len(tracklets)}</td>' in page
    reid = sum(t["n_reidentified"] for t in tracklets)
    assert f'<th scope="row">reidentifications</th><td>{reid} ' in page
    for s in sources:
        assert f'<td>{s["source"]}</td><td class="n">{s["n"]}</td>' in page
    table = page[page.index('<table class="coverage">'):]
    table = table[:table.index("</table>")]
    for c in coverage:
        never = html.escape(", ".join(c["never_seen"]) or "none")
        assert re.search(rf'<a href="#track-{c["track_id"]}">{c["track_id"]}</a></td>'
                         rf'.*?<td>{c["grade"]}</td>.*?<td>{never}</td>', table)
        assert f'id="track-{c["track_id"]}"' in page  # the row links to the track's section
        assert (index.parent / f"track-{c['track_id']}-filmstrip.png").is_file()
        assert f"track-{c['track_id']}-coverage.pdf" in page


@pytest.mark.slow
def test_printed_answers_equal_the_store_s_own(ran):
    out, result, _ = ran
    for query in QUERIES:
        assert query.title in result.stdout
        assert query.sql in result.stdout
        rows = _query(out / "store", query.sql)
        assert rows, query.title
        for row in rows:
            cells = BAR.join(re.escape(cell_text(v)) for v in row.values())
            assert re.search(BAR + cells + BAR, result.stdout), (query.title, row)
    left_a = _query(out / "store", QUERIES[0].sql)
    assert sum(r["frames"] for r in left_a) > 0  # the scene does show a left flank well


@pytest.mark.slow
def test_the_next_commands_are_printed_and_the_tool_opens(ran):
    out, result, opened = ran
    for command in next_commands(out, SCENARIO):
        assert command in result.stdout
    assert f"wildlift annotate --store {out / 'store'} {SCENARIO}" in result.stdout
    assert f"rerun {out / 'replay.rrd'}" in result.stdout
    assert f"cd {out / 'catalog'} && duckdb catalog.duckdb -c" in result.stdout
    assert len(opened) == 1
    assert opened[0]["store_path"] == out / "store" and opened[0]["video_id"] == SCENARIO
    assert opened[0]["port"] == 8080  # the command's own defaults fill the rest


def test_a_non_empty_folder_is_refused_in_one_line(tmp_path):
    (tmp_path / "old.txt").write_text("x")
    result = CliRunner().invoke(demo_command, ["--out", str(tmp_path), "--frames", "2"])
    assert result.exit_code == 1, result.output
    assert "not an empty folder" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert [p.name for p in tmp_path.iterdir()] == ["old.txt"]


def test_the_help_has_an_example():
    result = CliRunner().invoke(demo_command, ["--help"])
    assert result.exit_code == 0
    assert "Example:" in result.stdout and "wildlift demo --out" in result.stdout
    for option in ("--out", "--scenario", "--frames", "--open"):
        assert option in result.stdout
