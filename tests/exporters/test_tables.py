"""The CSV and MOTChallenge exports, read back by the csv module, polars and TrackEval's own
MOTChallenge loader, and checked against the ExportSet they came from."""

from __future__ import annotations

import configparser
import contextlib
import csv
import dataclasses
import io
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from support.golden import golden_texts

from exporters.source import ExportSet, load_export
from exporters.tables import (
    COVERAGE,
    COVERAGE_COLUMNS,
    METRE_COLUMNS,
    TRAJECTORIES,
    TRAJECTORY_COLUMNS,
    export_csv,
    export_mot,
    track_speeds,
)
from wildlift.service import open_for_reading

GOLDEN = Path(__file__).parent / "golden" / "tables"
SCALE = 0.4


def read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or ()), list(reader)


@pytest.fixture(scope="module")
def data(survey) -> ExportSet:
    return load_export(survey.store)


@pytest.fixture(scope="module")
def tables(survey, data, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tables") / "csv"
    export_csv(data, out, metres_per_unit={"herd": SCALE}, coverage_store=survey.store)
    return out


@pytest.fixture(scope="module")
def mot(data, tmp_path_factory) -> Path:
    # Written straight into a TrackEval tracker folder: TRACKERS/<tracker>/data/<seq>.txt.
    out = tmp_path_factory.mktemp("mot") / "trackers" / "wildlift" / "data"
    export_mot(data, out)
    return out


def by_key(rows: list[dict[str, str]]) -> dict[tuple[str, int, int], dict[str, str]]:
    return {(r["video_id"], int(r["track_id"]), int(r["frame"])): r for r in rows}


# --- CSV --------------------------------------------------------------------------------------

@pytest.mark.slow
def test_one_row_per_exported_box_and_no_rejected_one(survey, data, tables):
    header, rows = read_csv(tables / TRAJECTORIES)
    assert header == [*TRAJECTORY_COLUMNS, *METRE_COLUMNS]
    assert len(rows) == data.n_boxes
    video = data.videos[0]
    expected = {(video.video_id, int(t), int(f)) for t, f in
                zip(video.track_ids, video.frames, strict=True)}
    keyed = by_key(rows)
    assert set(keyed) == expected and len(keyed) == len(rows)
    assert ("herd", *survey.rejected) not in keyed
    assert keyed[("herd", *survey.edited)]["source"] == "edited"
    assert keyed[("herd", *survey.accepted)]["reviewed"] == "accepted"
    keys = [(r["video_id"], int(r["track_id"]), int(r["frame"])) for r in rows]
    assert keys == sorted(keys)
    frame = pl.read_csv(tables / TRAJECTORIES)
    assert frame.height == data.n_boxes and frame.columns == header
    assert frame["cx"].dtype == pl.Float64 and frame["track_id"].dtype == pl.Int64


@pytest.mark.slow
def test_values_are_the_semantic_boxes_and_camera_times(data, tables):
    keyed = by_key(read_csv(tables / TRAJECTORIES)[1])
    video = data.videos[0]
    heading = video.boxes.rotation[:, :, 0]
    for i in range(len(video.frames)):
        row = keyed[(video.video_id, int(video.track_ids[i]), int(video.frames[i]))]
        assert row["class"] == video.classes[i]
        assert float(row["t"]) == pytest.approx(video.cameras[int(video.frames[i])].t, abs=1e-6)
        got = [float(row[c]) for c in ("cx", "cy", "cz", "l", "w", "h")]
        want = [*video.boxes.center[i], *video.boxes.dims[i]]
        np.testing.assert_allclose(got, want, atol=1e-6)
        h = np.array([float(row[c]) for c in ("heading_x", "heading_y", "heading_z")])
        np.testing.assert_allclose(h, heading[i], atol=1e-6)
        assert np.linalg.norm(h) == pytest.approx(1.0, abs=1e-5)
        assert all(len(row[c].split(".")[1]) == 6 for c in ("cx", "t", "heading_x"))


@pytest.mark.slow
def test_speed_is_the_central_difference_over_the_tracks_neighbours(survey, data, tables):
    rows = read_csv(tables / TRAJECTORIES)[1]
    track = survey.rejected[0]  # the track with a gap where the rejected box was
    mine = sorted((r for r in rows if int(r["track_id"]) == track), key=lambda r: int(r["frame"]))
    assert len(mine) >= 4
    c = np.array([[float(r[k]) for k in ("cx", "cy", "cz")] for r in mine])
    t = np.array([float(r["t"]) for r in mine])
    video = data.videos[0]
    exact = {int(f): video.boxes.center[i] for i, f in enumerate(video.frames)
             if video.track_ids[i] == track}
    frames = [int(r["frame"]) for r in mine]
    times = np.array([video.cameras[f].t for f in frames])
    centers = np.array([exact[f] for f in frames])
    for k in (1, 2, len(mine) - 2):  # interior rows, the first across the gap
        hand = np.linalg.norm(centers[k + 1] - centers[k - 1]) / (times[k + 1] - times[k - 1])
        assert float(mine[k]["speed"]) == pytest.approx(hand, abs=1e-5)
        rounded = np.linalg.norm(c[k + 1] - c[k - 1]) / (t[k + 1] - t[k - 1])
        assert float(mine[k]["speed"]) == pytest.approx(rounded, rel=1e-3)
    first = np.linalg.norm(centers[1] - centers[0]) / (times[1] - times[0])
    last = np.linalg.norm(centers[-1] - centers[-2]) / (times[-1] - times[-2])
    assert float(mine[0]["speed"]) == pytest.approx(first, abs=1e-5)
    assert float(mine[-1]["speed"]) == pytest.approx(last, abs=1e-5)
    assert frames[1] - frames[0] == 2  # the rejected frame is not a neighbour


def test_speed_is_blank_for_a_single_frame_track():
    frames = np.array([0, 1, 2, 5])
    tracks = np.array([1, 1, 1, 2])
    centers = np.array([[0.0, 0, 0], [1, 0, 0], [3, 0, 0], [9, 9, 9]])
    times = np.array([0.0, 0.5, 1.0, 2.5])
    speed = track_speeds(frames, tracks, centers, times)
    np.testing.assert_allclose(speed[:3], [2.0, 3.0, 4.0])
    assert np.isnan(speed[3])


@pytest.mark.slow
def test_metre_columns_scale_by_the_factor(data, tables, tmp_path):
    rows = read_csv(tables / TRAJECTORIES)[1]
    for row in rows:
        for unit, metre in zip(("cx", "cy", "cz", "l", "w", "h", "speed"), METRE_COLUMNS,
                               strict=True):
            if row[unit] == "":
                assert row[metre] == ""
            else:
                assert float(row[metre]) == pytest.approx(float(row[unit]) * SCALE, abs=2e-6)
    plain = tmp_path / "plain"
    export_csv(data, plain)
    header, plain_rows = read_csv(plain / TRAJECTORIES)
    assert header == list(TRAJECTORY_COLUMNS) and len(plain_rows) == len(rows)
    assert not (plain / COVERAGE).exists()
    other = tmp_path / "other"
    export_csv(data, other, metres_per_unit={"another-video": 2.0})
    header, other_rows = read_csv(other / TRAJECTORIES)
    assert header[-len(METRE_COLUMNS):] == list(METRE_COLUMNS)
    assert all(r[m] == "" for r in other_rows for m in METRE_COLUMNS)


@pytest.mark.slow
def test_coverage_rows_are_the_stores_view(survey, data, tables):
    header, rows = read_csv(tables / COVERAGE)
    assert header == list(COVERAGE_COLUMNS)
    with open_for_reading(survey.store) as opened:
        store = opened.query("SELECT * FROM coverage ORDER BY track_id").to_pylist()
    tracks = {int(t) for t in data.videos[0].track_ids}
    store = [s for s in store if s["track_id"] in tracks]
    assert [int(r["track_id"]) for r in rows] == [s["track_id"] for s in store]
    for row, s in zip(rows, store, strict=True):
        assert row["never_seen"] == ";".join(s["never_seen"])
        assert row["grade"] == s["grade"]
        assert row["hard_to_photograph"] == ("true" if s["hard_to_photograph"] else "false")
        assert float(row["c_front"]) == pytest.approx(s["c_front"], abs=1e-6)
        assert row["primary_occluder"] == ("" if s["primary_occluder"] is None
                                           else str(s["primary_occluder"]))
    assert pl.read_csv(tables / COVERAGE).height == len(rows)


@pytest.mark.slow
def test_the_same_boxes_give_the_same_bytes(survey, data, tables, tmp_path):
    export_csv(data, tmp_path / "again", metres_per_unit={"herd": SCALE},
               coverage_store=survey.store)
    for name in (TRAJECTORIES, COVERAGE):
        assert (tmp_path / "again" / name).read_bytes() == (tables / name).read_bytes()


@pytest.mark.slow
def test_golden_header_lines(data, tables, mot, tmp_path):
    export_csv(data, tmp_path / "plain")
    ours = {
        "trajectories_header.csv": (tmp_path / "plain" / TRAJECTORIES),
        "trajectories_metres_header.csv": tables / TRAJECTORIES,
        "coverage_header.csv": tables / COVERAGE,
    }
    lines = {name: path.read_text().splitlines(keepends=True)[0] for name, path in ours.items()}
    lines["seqinfo_keys.txt"] = "".join(
        f"{k}\n" for k in _seqinfo(mot / "seqinfo" / "herd.ini"))
    assert golden_texts(GOLDEN, lines) == lines


# --- MOTChallenge -----------------------------------------------------------------------------

def _seqinfo(path: Path) -> dict[str, str]:
    ini = configparser.ConfigParser()
    ini.optionxform = str  # keep MOTChallenge's camelCase keys
    ini.read(path)
    return dict(ini["Sequence"])


def _masked(data: ExportSet):
    video = data.videos[0]
    keep = np.isfinite(video.bbox2d).all(axis=1)
    return video, keep


@pytest.mark.slow
def test_mot_rows_follow_the_format(data, mot):
    video, keep = _masked(data)
    lines = (mot / "herd.txt").read_text().splitlines()
    assert len(lines) == int(keep.sum()) > 0
    rows = [line.split(",") for line in lines]
    assert all(len(r) == 10 and r[7:] == ["-1", "-1", "-1"] for r in rows)
    keys = [(int(r[0]), int(r[1])) for r in rows]
    assert keys == sorted(keys) and len(set(keys)) == len(keys)
    expected = {}
    for i in np.nonzero(keep)[0]:
        x1, y1, x2, y2 = video.bbox2d[i]
        score = video.scores[i]
        expected[(int(video.frames[i]) + 1, int(video.track_ids[i]))] = (
            [x1, y1, x2 - x1, y2 - y1], 1.0 if np.isnan(score) else score)
    assert set(keys) == set(expected)
    assert min(k[0] for k in keys) == int(video.frames.min()) + 1 >= 1
    for r in rows:
        box, conf = expected[(int(r[0]), int(r[1]))]
        np.testing.assert_allclose([float(v) for v in r[2:6]], box, atol=1e-6)
        assert float(r[6]) == pytest.approx(conf, abs=1e-6)
    info = _seqinfo(mot / "seqinfo" / "herd.ini")
    assert info["name"] == "herd" and info["imExt"] == ".jpg"
    assert (int(info["imWidth"]), int(info["imHeight"])) == (video.width, video.height)
    assert int(info["seqLength"]) == max(video.cameras) + 1
    assert float(info["frameRate"]) == pytest.approx(15.0)


@pytest.mark.slow
def test_trackeval_reads_the_files_and_scores_them_perfect_against_themselves(data, mot):
    trackeval = pytest.importorskip("trackeval")
    video, keep = _masked(data)
    root = mot.parents[2]
    gt = root / "gt" / "herd"
    (gt / "gt").mkdir(parents=True)
    shutil.copyfile(mot / "seqinfo" / "herd.ini", gt / "seqinfo.ini")
    (root / "gt" / "seqmaps").mkdir()
    (root / "gt" / "seqmaps" / "WILD-train.txt").write_text("name\nherd\n")
    # Ground truth from the same boxes: "consider, pedestrian, visible".
    gt_lines = [",".join(line.split(",")[:6] + ["1", "1", "1"])
                for line in (mot / "herd.txt").read_text().splitlines()]
    (gt / "gt" / "gt.txt").write_text("\n".join(gt_lines) + "\n")
    config = trackeval.datasets.MotChallenge2DBox.get_default_dataset_config()
    config.update(GT_FOLDER=str(root / "gt"), TRACKERS_FOLDER=str(root / "trackers"),
                  OUTPUT_FOLDER=str(root / "out"), TRACKERS_TO_EVAL=["wildlift"],
                  BENCHMARK="WILD", SKIP_SPLIT_FOL=True, DO_PREPROC=False, PRINT_CONFIG=False)
    with contextlib.redirect_stdout(io.StringIO()):
        dataset = trackeval.datasets.MotChallenge2DBox(config)
    # The sequence length came from our seqinfo.ini, through TrackEval's own parser.
    assert dataset.seq_lengths == {"herd": max(video.cameras) + 1}
    raw = dataset._load_raw_file("wildlift", "herd", is_gt=False)
    for t in range(raw["num_timesteps"]):
        rows = [i for i in np.nonzero(keep)[0] if video.frames[i] == t]
        order = np.argsort(video.track_ids[rows], kind="stable")
        rows = [rows[k] for k in order]
        assert raw["tracker_ids"][t].tolist() == [int(video.track_ids[i]) for i in rows]
        want = np.array([[b[0], b[1], b[2] - b[0], b[3] - b[1]]
                         for b in video.bbox2d[rows]]).reshape(-1, 4)
        np.testing.assert_allclose(raw["tracker_dets"][t], want, atol=1e-6)
    assert sum(len(x) for x in raw["tracker_ids"]) == int(keep.sum())
    eval_config = trackeval.Evaluator.get_default_eval_config()
    eval_config.update(PRINT_RESULTS=False, PRINT_CONFIG=False, TIME_PROGRESS=False,
                       OUTPUT_SUMMARY=False, OUTPUT_DETAILED=False, PLOT_CURVES=False,
                       USE_PARALLEL=False, DISPLAY_LESS_PROGRESS=True)
    quiet = {"PRINT_CONFIG": False}
    with contextlib.redirect_stdout(io.StringIO()):
        results, _ = trackeval.Evaluator(eval_config).evaluate(
            [dataset], [trackeval.metrics.CLEAR(quiet), trackeval.metrics.Identity(quiet)])
    scores = results["MotChallenge2DBox"]["wildlift"]["herd"]["pedestrian"]
    assert scores["CLEAR"]["MOTA"] == pytest.approx(1.0)
    assert scores["Identity"]["IDF1"] == pytest.approx(1.0)


@pytest.mark.slow
def test_mot_skips_boxes_without_a_mask_and_is_deterministic(data, mot, tmp_path):
    video = data.videos[0]
    bbox = video.bbox2d.copy()
    bbox[0] = np.nan
    scores = video.scores.copy()
    scores[1] = np.nan
    changed = ExportSet([dataclasses.replace(video, bbox2d=bbox, scores=scores)], data.position)
    result = export_mot(changed, tmp_path / "m")
    lines = (tmp_path / "m" / "herd.txt").read_text().splitlines()
    assert result.n_boxes == len(lines) == len((mot / "herd.txt").read_text().splitlines()) - 1
    first = f"{int(video.frames[0]) + 1},{int(video.track_ids[0])},"
    assert not any(line.startswith(first) for line in lines)
    second = f"{int(video.frames[1]) + 1},{int(video.track_ids[1])},"
    assert [line.split(",")[6] for line in lines if line.startswith(second)] == ["1"]
    export_mot(data, tmp_path / "again")
    assert (tmp_path / "again" / "herd.txt").read_bytes() == (mot / "herd.txt").read_bytes()
    assert ((tmp_path / "again" / "seqinfo" / "herd.ini").read_bytes()
            == (mot / "seqinfo" / "herd.ini").read_bytes())
