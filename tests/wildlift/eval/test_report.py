"""A simulated flight through every stage, measured and summarised; the eval commands."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from wildlift.cli import main
from wildlift.eval import suite
from wildlift.eval.boxes import synthetic_reconstruction_truth, true_boxes_in_recon
from wildlift.eval.effort import acceptable, simulate_annotator, yaw_error_deg
from wildlift.eval.report import OURS, UNSTITCHED, measure_video, method_names, summarise
from wildlift.geometry import OrientedBoxes
from wildlift.geometry.iou import iou_3d
from wildlift.pipeline import run_video
from wildlift.service import open_for_reading
from wildlift.sim import simulate

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight") / "f"
    simulate(out, "zebra-crossing", 0, frames=30, size=(512, 288))
    return out


@pytest.fixture(scope="module")
def store(tmp_path_factory, flight):
    path = tmp_path_factory.mktemp("store") / "s"
    run_video(path, flight / "video.mp4", prompt=["zebra"], telemetry=flight / "video.SRT",
              video_id="v")
    return path


@pytest.fixture(scope="module")
def raw(store, flight):
    return measure_video(store, "v", flight, name="zc", annotator=True)


def _events(store):
    with open_for_reading(store) as opened:
        return opened.query("SELECT count(*) AS n FROM events").to_pylist()[0]["n"]


def test_measuring_only_reads_the_store(store, flight, raw):
    before = _events(store)
    measure_video(store, "v", flight, baselines=False, annotator=True)
    assert _events(store) == before
    # The one note: the 3D ablation's gates are the paper's, not the normalised ones.
    assert raw["effort"] and len(raw["notes"]) == 1 and "3D ablation" in raw["notes"][0]


def test_every_method_scores_the_same_boxes(store, raw):
    with open_for_reading(store) as opened:
        detections = {(r["frame"], r["x1"], r["y1"], r["x2"], r["y2"]) for r in opened.query(
            "SELECT frame, x1, y1, x2, y2 FROM detections").to_pylist()}
    # ours as run (normalised gates, the default) and re-tracked with absolute ones
    assert set(raw["predicted"]) == set(method_names(True)) - {f"{OURS}:normalised"}
    for method, rows in raw["predicted"].items():
        assert rows and {(r[0], *r[2:6]) for r in rows} <= detections, method
    # the paper's protocol: its truth is made of detection boxes too
    assert {(r[0], *r[2:6]) for r in raw["truth"]["detections"]} <= detections


def test_our_figures_agree_with_the_store(store, raw):
    summary = summarise([raw])
    ours = summary["tracking"]["detections"]["all"][OURS]
    with open_for_reading(store) as opened:
        tracks = opened.query("SELECT count(DISTINCT track_id) AS n FROM detections WHERE "
                              "track_id IS NOT NULL").to_pylist()[0]["n"]
    assert ours["IDs"] == tracks
    truth_boxes = {tuple(r[:1] + r[2:6]) for r in raw["truth"]["detections"]}
    tracked = {tuple(r[:1] + r[2:6]) for r in raw["predicted"][OURS]}
    assert (ours["Recall"] == 1.0) == (truth_boxes <= tracked)
    assert ours["GT_IDs"] == len({r[1] for r in raw["truth"]["detections"]})
    for group in ("zebra", "all"):
        assert summary["boxes"][group]["boxes"] > 0
        assert 0.0 <= summary["viewpoints"][group]["accuracy"] <= 1.0
    for key in ("effort", "effort_confidence"):
        effort = summary[key]["all"]
        assert effort["finished"] and 0 < effort["keyframes"] <= effort["frames"]
        assert effort["edits"] == 2 * effort["keyframes"]
        assert effort["looked"] >= effort["keyframes"]


@pytest.mark.parametrize("rule", ["confidence", "worst"])
def test_the_annotator_leaves_every_frame_acceptable(tmp_path, flight, store, rule):
    import shutil

    copy = tmp_path / "s"
    shutil.copytree(store, copy)
    truth = synthetic_reconstruction_truth(flight)
    efforts = simulate_annotator(copy, "v", flight, truth=truth, species={}, rule=rule)
    assert all(e.accepted_after == e.frames and e.rule == rule for e in efforts)
    # A person looks at a frame before fixing it; the oracle only at those it fixes.
    assert all(e.looked >= e.keyframes for e in efforts)
    if rule == "worst":
        assert all(e.looked == e.keyframes for e in efforts)
    # checked afresh from the store's boxes view
    from wildlift.eval.effort import _track_frames

    for track_id, pairs in _track_frames(copy, "v", flight).items():
        with open_for_reading(copy) as opened:
            rows = {r["frame"]: r for r in opened.query(
                "SELECT * FROM boxes WHERE track_id = ?", [track_id]).to_pylist()}
        boxes = OrientedBoxes(*(np.array([[rows[f][k] for k in names] for f, _ in pairs])
                                for names in (("cx", "cy", "cz"), ("l", "w", "h"),
                                              ("qw", "qx", "qy", "qz"))))
        true = [true_boxes_in_recon(flight, f, [k], truth=truth) for f, k in pairs]
        rot = np.concatenate([t.rotation for t in true])
        true_boxes = OrientedBoxes.from_matrices(np.concatenate([t.center for t in true]),
                                                 np.concatenate([t.dims for t in true]), rot)
        assert acceptable(iou_3d(boxes, true_boxes), yaw_error_deg(boxes.rotation, rot)).all()
        keyframes = sum(1 for f, _ in pairs if rows[f]["keyframe"] == "full")
        assert keyframes == next(e.keyframes for e in efforts if e.track_id == track_id)


def test_eval_command_prints_tables_and_json(store, flight):
    runner = CliRunner()
    result = runner.invoke(main, ["eval", "--store", str(store), "v", "--ground-truth",
                                  str(flight), "--no-baselines"])
    assert result.exit_code == 0, result.output
    assert "### Goals" in result.output and "**WildLIFT-RT**" in result.output
    assert "<!--" not in result.output
    result = runner.invoke(main, ["eval", "--store", str(store), "v", "--ground-truth",
                                  str(flight), "--no-baselines", "--format", "json"])
    summary = json.loads(result.output)
    # Ours as people see the identities (stitched), and the tracker's own.
    assert list(summary["tracking"]["detections"]["all"]) == [OURS, UNSTITCHED]


def test_eval_command_errors_are_one_line(store, tmp_path):
    result = CliRunner().invoke(main, ["eval", "--store", str(store), "v", "--ground-truth",
                                       str(tmp_path)])
    assert result.exit_code != 0
    assert "not a simulated flight" in result.output
    assert len(result.output.strip().splitlines()) == 1
    result = CliRunner().invoke(main, ["eval-suite", "--scenario", "dodo", "--out",
                                       str(tmp_path / "E.md")])
    assert result.exit_code != 0 and "unknown scenario dodo" in result.output
    assert not (tmp_path / "E.md").exists()


def test_eval_suite_writes_only_its_part(raw, tmp_path):
    raw_dir = tmp_path / "raw"
    raw_dir.mkdir()
    (raw_dir / "zc.json").write_text(json.dumps(raw))
    out = tmp_path / "EVALUATION.md"
    out.write_text("# Evaluation\n\nOur discussion.\n")
    runner = CliRunner()
    result = runner.invoke(main, ["eval-suite", "--from-raw", str(raw_dir), "--out", str(out)])
    assert result.exit_code == 0, result.output
    first = out.read_text()
    assert first.startswith("# Evaluation\n\nOur discussion.\n")
    assert suite.BEGIN in first and suite.END in first and "ByteTrack (matched)" in first
    out.write_text(first + "\nMore words after.\n")
    runner.invoke(main, ["eval-suite", "--from-raw", str(raw_dir), "--out", str(out)])
    again = out.read_text()
    assert again.count(suite.BEGIN) == 1 and again.endswith("More words after.\n")
    assert again == first + "\nMore words after.\n"
