"""WildLIFT-V on a simulated zebra herd: occlusion and effective visibility of the true
boxes against the renderer's own measurement, then the whole stage through the store.

The renderer measures face occlusion by casting the same 8 x 8 rays per face against the
animals' real bodies (ellipsoids), so the gap to our ray-vs-box estimate on the true boxes
is the error of approximating a body by its box (a box is larger than the body: it
over-states occlusion). Measured when this test was written (deterministic): see the
bounds below; they leave room for platform differences, not for a regression.
"""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner
from support.sim import fitted_store

from wildlift import service as store_service
from wildlift.annotate.service import label_faces
from wildlift.cli import main
from wildlift.eval.viewpoints import score_against_truth, true_box_occlusion
from wildlift.sim import PRESETS, SimOptions, simulate
from wildlift.viewpoint.service import ViewpointSettings, compute_viewpoints
from wildlift.viewpoint.visibility import VIEW_FACES

SCENARIO, FRAMES, SIZE = "zebra-herd", 40, (320, 180)
MAX_OCCLUSION_MAE = 5.0  # percentage points; measured 2.1 over 604 faces
MAX_E_MAE = 0.05  # measured 0.020
MIN_ACCURACY = 0.85  # measured 0.90 over 970 decisions (top 1.0, flanks 0.83-0.86)
MAX_PIPELINE_OCCLUSION_MAE = 6.0  # measured 1.7 over 508 faces


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    path = tmp_path_factory.mktemp("viewpoint-sim") / "flight"
    # The harsh preset the bounds above were measured under.
    simulate(path, SCENARIO, 0, frames=FRAMES, size=SIZE,
             options=SimOptions(reconstruction=PRESETS["harsh"]))
    return path


@pytest.fixture(scope="module")
def store(flight, tmp_path_factory):
    path = tmp_path_factory.mktemp("viewpoint-store") / "store"
    fitted_store(flight, path, "v")
    return path


def _query(store, sql: str, params=()) -> list[dict]:
    with store_service.open_for_reading(store) as opened:
        return opened.query(sql, list(params)).to_pylist()


@pytest.mark.slow
def test_box_occlusion_of_the_true_boxes_matches_the_renderer(flight):
    pairs = true_box_occlusion(flight)
    assert len(pairs.ours) > 500 and np.count_nonzero(pairs.truth) > 20  # the herd overlaps
    assert pairs.mae() < MAX_OCCLUSION_MAE
    assert np.mean(np.abs(pairs.e_ours - pairs.e_truth)) < MAX_E_MAE
    # A box holds its body, so it hides at least what the body hides, nearly always.
    assert np.mean(pairs.ours + 1e-9 >= pairs.truth) > 0.9


@pytest.mark.slow
def test_the_stage_fills_every_view_and_answers_the_left_flank_query(store):
    run = compute_viewpoints(store, "v")
    n_boxes = _query(store, "SELECT count(*) AS n FROM boxes WHERE video_id = 'v'")[0]["n"]
    rows = _query(store, "SELECT * FROM face_visibility WHERE video_id = 'v'")
    assert len(rows) == 5 * n_boxes and {r["face"] for r in rows} == set(VIEW_FACES)
    assert {r["run_id"] for r in rows} == {run.run_id}
    for r in rows:
        assert 0 <= r["q"] <= 1 and 0 <= r["e"] <= 1 and r["grade"] in "ABCF"
        if not r["visible"]:
            assert r["q"] == 0 and r["e"] == 0 and r["grade"] == "F"
            assert r["occlusion_pct"] is None
    coverage = _query(store, "SELECT * FROM coverage WHERE video_id = 'v' ORDER BY track_id")
    assert len(coverage) == run.n_tracks == len(run.grades)
    assert all(0 <= c["diversity"] <= 1 and c["grade"] in "ABCF" for c in coverage)
    # The query the design promises: one SELECT.
    left_a = _query(store, "SELECT track_id, frame FROM face_visibility WHERE face = 'left' "
                    "AND grade = 'A'")
    assert all(r["frame"] >= 0 for r in left_a)
    views = _query(store, "SELECT wildbook, elevation_deg FROM frame_viewpoints")
    assert len(views) == n_boxes
    # A drone 10-30 m up sees the herd from above: mostly up* viewpoints.
    assert np.mean([v["wildbook"].startswith("up") for v in views]) > 0.5
    exemplars = _query(store, "SELECT track_id, face, frame FROM exemplars ORDER BY 1, 2, 3")
    for group in _groups(exemplars):
        frames = [e["frame"] for e in group]
        assert all(abs(a - b) >= 10 for i, a in enumerate(frames) for b in frames[i + 1:])
    runs = _query(store, "SELECT as_of_position FROM viewpoint_runs")
    assert len(runs) == 1 and runs[0]["as_of_position"] > 0


@pytest.mark.slow
def test_visibility_decisions_and_occlusion_against_the_truth(store, flight):
    compute_viewpoints(store, "v")
    scores = score_against_truth(store, "v", flight)
    assert scores.unmatched < 0.05 * len(scores.visible) and len(scores.visible) > 500
    accuracy = float(np.mean(scores.visible == scores.facing))
    assert accuracy > MIN_ACCURACY, accuracy
    top = scores.face == "top"
    assert np.mean(scores.visible[top] == scores.facing[top]) > 0.95
    assert scores.occlusion.mae() < MAX_PIPELINE_OCCLUSION_MAE, scores.occlusion.mae()


def _groups(rows):
    out: dict[tuple, list] = {}
    for r in rows:
        out.setdefault((r["track_id"], r["face"]), []).append(r)
    return out.values()


@pytest.mark.slow
def test_a_new_run_replaces_the_last_and_follows_the_labels(store):
    compute_viewpoints(store, "v")
    track, frame = _query(store, "SELECT track_id, frame FROM boxes ORDER BY track_id, frame "
                          "LIMIT 1")[0].values()
    before = {r["face"]: r["q"] for r in _query(
        store, "SELECT face, q FROM face_visibility WHERE track_id = ? AND frame = ?",
        [track, frame])}
    # Turn the animal round: what was the front is now the back.
    label_faces(store, "v", track, frame, front="-x", top="+z", left="-y")
    run = compute_viewpoints(store, "v", ViewpointSettings(grid=4))
    after = {r["face"]: r["q"] for r in _query(
        store, "SELECT face, q FROM face_visibility WHERE track_id = ? AND frame = ?",
        [track, frame])}
    assert after["front"] == pytest.approx(before["back"])
    assert after["left"] == pytest.approx(before["right"])
    assert after["top"] == pytest.approx(before["top"])
    assert {r["run_id"] for r in _query(store, "SELECT DISTINCT run_id FROM coverage")} == {
        run.run_id}
    assert len(_query(store, "SELECT * FROM viewpoint_runs")) >= 2
    # Incremental views equal a rebuild from the log.
    tables = ("face_visibility", "coverage", "exemplars", "frame_viewpoints",
              "viewpoint_suggestions", "face_summary")
    with store_service.open_store(store) as opened:
        snapshot = {t: sorted(map(str, opened.query(f"SELECT * FROM {t}").to_pylist()))
                    for t in tables}
        opened.rebuild("viewpoint")
        for t in tables:
            assert sorted(map(str, opened.query(f"SELECT * FROM {t}").to_pylist())) == \
                snapshot[t], t


@pytest.mark.slow
def test_the_cli_scores_and_draws_the_report(store, tmp_path):
    report = tmp_path / "report"
    result = CliRunner().invoke(main, ["viewpoints", "--store", str(store), "v",
                                       "--report", str(report), "--min-separation", "5"])
    assert result.exit_code == 0, result.output
    assert "grades" in result.stdout and "report:" in result.stdout
    index = (report / "index.html").read_text()
    tracks = _query(store, "SELECT track_id FROM coverage ORDER BY 1")
    for t in tracks:
        for kind in ("filmstrip", "quality", "box", "coverage"):
            assert (report / f"track-{t['track_id']}-{kind}.png").stat().st_size > 1000
            assert f"track-{t['track_id']}-{kind}.pdf" in index
    assert (report / "occlusion.png").is_file()
    bad = CliRunner().invoke(main, ["viewpoints", "--store", str(store), "v",
                                    "--set", "grades.nope=1"])
    assert bad.exit_code == 1 and "grades.FIELD=JSON" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    missing = CliRunner().invoke(main, ["viewpoints", "--store", str(store), "nope"])
    assert missing.exit_code == 1 and "not in the store" in missing.stderr

