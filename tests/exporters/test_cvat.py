"""`export_cvat` on the survey: CVAT for video 1.1 XML that a small XSD of our own accepts
(CVAT publishes no XSD for the format; its importer and its docs' examples define it), that
re-implementations of CVAT's importer and of kabr-tools' readers read back as our tracks,
and a golden file of a tiny export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from lxml import etree
from support.golden import golden_texts
from support.holder import holding

from exporters.cvat import CvatBox, CvatTask, CvatTrack, cvat_document, export_cvat, video_tracks
from exporters.source import REVIEWED_SOURCES, load_export
from wildlift.cli import main

DATA = Path(__file__).parents[1] / "data"
XSD = DATA / "cvat_video_1_1.xsd"
GOLDEN = Path(__file__).parent / "golden" / "cvat" / "tiny.xml"


@pytest.fixture(scope="module")
def data(survey):
    return load_export(survey.store)


@pytest.fixture(scope="module")
def exported(data, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cvat") / "out"
    export_cvat(data, out)
    return out / "herd.xml"


# --- re-implementations of the readers (read to learn, never copied) ---------------------

def cvat_import(path: Path) -> dict[int, dict]:
    """CVAT's importer rules for a track: keep only keyframe boxes; a track is present from
    a non-outside keyframe until the next outside keyframe, interpolated between."""
    root = etree.parse(str(path)).getroot()
    out = {}
    for track in root.iterfind("track"):
        shapes = []
        for box in track.iter("box"):
            assert {"frame", "outside", "occluded", "keyframe", "xtl", "ytl", "xbr",
                    "ybr"} <= set(box.attrib)
            if box.attrib["keyframe"] == "1":
                shapes.append((int(box.attrib["frame"]), box.attrib["outside"] == "1",
                               [float(box.attrib[k]) for k in ("xtl", "ytl", "xbr", "ybr")],
                               {a.attrib["name"]: a.text for a in box.iterfind("attribute")}))
        out[int(track.attrib["id"])] = {"label": track.attrib["label"], "shapes": shapes}
    return out


def kabr_tracks_extractor(path: Path) -> tuple[int, dict[int, dict[int, list[int]]]]:
    """kabr-tools' tracks_extractor: meta/task/size, every box, int(float(x))."""
    root = etree.parse(str(path)).getroot()
    annotated: dict[int, dict[int, list[int]]] = {}
    for track in root.iterfind("track"):
        for box in track.iter("box"):
            annotated.setdefault(int(box.attrib["frame"]), {})[int(track.attrib["id"])] = [
                int(float(box.attrib[k])) for k in ("xtl", "ytl", "xbr", "ybr")]
    size = int("".join(root.find("meta").find("task").find("size").itertext()))
    return size, annotated


def kabr_cvat2ultralytics(path: Path) -> tuple[int, int, int, dict[int, dict[int, list]]]:
    """kabr-tools' cvat2ultralytics: meta/task size and original_size; boxes up to each
    track's last keyframe, normalised centre and size."""
    root = etree.parse(str(path)).getroot()
    task = root.find("meta").find("task")
    size = int("".join(task.find("size").itertext()))
    width = int("".join(task.find("original_size").find("width").itertext()))
    height = int("".join(task.find("original_size").find("height").itertext()))
    ends = {}
    for track in root.iterfind("track"):
        for box in track.iter("box"):
            if int(box.attrib["keyframe"]) == 1:
                ends[int(track.attrib["id"])] = int(box.attrib["frame"])
    labels: dict[int, dict[int, list]] = {}
    for track in root.iterfind("track"):
        ident = int(track.attrib["id"])
        for box in track.iter("box"):
            frame = int(box.attrib["frame"])
            if frame <= ends[ident]:
                x1, y1, x2, y2 = (float(box.attrib[k]) for k in ("xtl", "ytl", "xbr", "ybr"))
                labels.setdefault(frame, {})[ident] = [
                    track.attrib["label"].lower().capitalize(), (x1 + x2) / 2 / width,
                    (y1 + y2) / 2 / height, (x2 - x1) / width, (y2 - y1) / height]
    return size, width, height, labels


# --- the export ----------------------------------------------------------------------------

@pytest.mark.slow
def test_the_xml_is_valid_against_the_schema_and_deterministic(data, exported, tmp_path):
    schema = etree.XMLSchema(etree.parse(str(XSD)))
    doc = etree.parse(str(exported))
    assert schema.validate(doc), schema.error_log
    export_cvat(data, tmp_path / "again")
    assert (tmp_path / "again" / "herd.xml").read_bytes() == exported.read_bytes()
    text = exported.read_text()
    assert "<dumped>" not in text and "<created>" not in text  # no dates


@pytest.mark.slow
def test_cvat_reads_our_tracks_at_the_videos_frame_numbers(data, exported):
    video = data.videos[0]
    tracks = cvat_import(exported)
    assert set(tracks) == {int(t) for t in np.unique(video.track_ids)}
    sampled = sorted(video.source_frames)
    for track, t in tracks.items():
        rows = sorted(np.nonzero(video.track_ids == track)[0], key=lambda i: video.frames[i])
        present = [(f, box) for f, outside, box, _ in t["shapes"] if not outside]
        assert [f for f, _ in present] == [video.source_frames[int(video.frames[i])]
                                           for i in rows]
        for (_, box), i in zip(present, rows, strict=True):
            np.testing.assert_allclose(box, video.bbox2d[i], atol=0.005)
        assert t["label"] == video.classes[rows[0]]
        # An outside keyframe closes every run of sampled frames, except at the last one.
        frames = [int(video.frames[i]) for i in rows]
        closing = [f for f, outside, _, _ in t["shapes"] if outside]
        expected = [video.source_frames[sampled[sampled.index(f) + 1]] for f in frames
                    if f != sampled[-1] and sampled[sampled.index(f) + 1] not in frames]
        assert closing == expected
    root = etree.parse(str(exported)).getroot()
    task = root.find("meta/task")
    assert task.findtext("mode") == "interpolation"
    assert int(task.findtext("size")) == video.n_frames
    assert int(task.findtext("stop_frame")) == video.n_frames - 1
    assert (int(task.findtext("original_size/width")),
            int(task.findtext("original_size/height"))) == (video.width, video.height)
    assert sorted(x.text for x in task.iterfind("labels/label/name")) == sorted(
        set(video.classes))


@pytest.mark.slow
def test_the_box_a_person_set_carries_manual_and_its_track_is_manual(survey, data, exported):
    video = data.videos[0]
    tracks = cvat_import(exported)
    track, frame = survey.edited
    edited_source = video.source_frames[frame]
    for ident, t in tracks.items():
        for f, _outside, _, attrs in t["shapes"]:
            assert attrs["manual"] == ("true" if (ident, f) == (track, edited_source)
                                       else "false")
    sources = {int(x.attrib["id"]): x.attrib["source"]
               for x in etree.parse(str(exported)).getroot().iterfind("track")}
    manual = {int(t) for t, s in zip(video.track_ids, video.sources, strict=True)
              if s in REVIEWED_SOURCES}
    assert {t for t, s in sources.items() if s == "manual"} == manual == {track}


@pytest.mark.slow
def test_kabr_tools_readers_read_the_file(data, exported):
    video = data.videos[0]
    size, annotated = kabr_tracks_extractor(exported)
    assert size == video.n_frames and max(annotated) < size
    for i in range(len(video.frames)):
        source = video.source_frames[int(video.frames[i])]
        assert annotated[source][int(video.track_ids[i])] == [
            int(float(f"{v:.2f}")) for v in video.bbox2d[i]]
    size, width, height, labels = kabr_cvat2ultralytics(exported)
    assert (width, height) == (video.width, video.height)
    some = labels[video.source_frames[int(video.frames[0])]][int(video.track_ids[0])]
    assert some[0] == video.classes[0].capitalize() and 0 < some[1] < 1 and 0 < some[3] < 1


def test_golden_tiny_export():
    task = CvatTask("DJI_0068", 300, 5472, 3078, "DJI_0068.MP4", ["zebra"])
    tracks = [CvatTrack(1, "zebra", "manual", [
        CvatBox(0, 2011, 1883, 2133.5, 1978, manual=True), CvatBox(10, 2012, 1882, 2134, 1978),
        CvatBox(20, 2012, 1882, 2134, 1978, outside=True), CvatBox(40, 2013.25, 1882, 2135, 1977),
    ]), CvatTrack(2, "zebra", "auto", [CvatBox(10, 2513, 1921, 2615, 1991)])]
    text = cvat_document(task, tracks)
    assert golden_texts(GOLDEN.parent, {GOLDEN.name: text}) == {GOLDEN.name: text}
    schema = etree.XMLSchema(etree.parse(str(XSD)))
    assert schema.validate(etree.fromstring(text.encode())), schema.error_log


@pytest.mark.slow
def test_the_command_writes_one_file_per_video(survey, tmp_path):
    result = CliRunner().invoke(main, ["export", "cvat", "--store", str(survey.store),
                                       str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert "boxes from 1 videos" in result.stdout
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["herd.xml"]


@pytest.mark.slow
def test_video_tracks_leave_out_boxes_without_a_mask(data):
    from dataclasses import replace

    video = data.videos[0]
    bbox = video.bbox2d.copy()
    bbox[0] = np.nan
    _, tracks = video_tracks(replace(video, bbox2d=bbox))
    n = sum(1 for t in tracks for b in t.boxes if not b.outside)
    assert n == len(video.frames) - 1


# --- import back into the same video ------------------------------------------------------

@pytest.fixture
def store_copy(survey, tmp_path):
    import shutil

    store = tmp_path / "store"
    shutil.copytree(survey.store, store)
    return store


def _head(store: Path) -> int:
    from wildlift import service as store_service

    with store_service.open_for_reading(store) as opened:
        return opened.head_position()


@pytest.mark.slow
def test_our_export_imports_back_with_no_disagreement(store_copy, exported, data):
    from wildlift import reads
    from wildlift.interchange.cvat import import_cvat, import_report

    report = import_cvat(store_copy, "herd", exported)
    video = data.videos[0]
    assert report.convention == "cvat"
    assert report.n_boxes == report.n_matched == len(video.frames)
    assert report.n_disagreements == 0 and report.edits == [] and report.switches == []
    identities = reads.detection_identities(store_copy, "herd")
    with __import__("wildlift.service", fromlist=["x"]).open_for_reading(store_copy) as o:
        rows = o.query("SELECT frame, det_id, cvat_track_id, iou FROM imported_tracks "
                       "WHERE import_id = ?", [report.import_id]).to_pylist()
    assert len(rows) == len(video.frames)
    assert all(identities[r["frame"], r["det_id"]] == r["cvat_track_id"] for r in rows)
    assert min(r["iou"] for r in rows) > 0.99
    assert import_report(store_copy, "herd").lines() == report.lines()


@pytest.mark.slow
def test_two_tracks_swapped_from_a_frame_on_are_named_with_the_frame(store_copy, exported,
                                                                    data, tmp_path):
    from wildlift.interchange.cvat import import_cvat

    video = data.videos[0]
    root = etree.parse(str(exported)).getroot()
    frames_of = {int(t.attrib["id"]): {int(b.attrib["frame"]) for b in t.iter("box")
                                       if b.attrib["outside"] == "0"}
                 for t in root.iterfind("track")}
    # Two tracks seen together on at least three sampled frames.
    pairs = [(a, b) for a in frames_of for b in frames_of if a < b
             and len(frames_of[a] & frames_of[b]) >= 3]
    a, b = pairs[0]
    common = sorted(frames_of[a] & frames_of[b])
    at = common[1]  # source frame
    tracks = {int(t.attrib["id"]): t for t in root.iterfind("track")}
    # Move the boxes of both tracks from `at` on to the other track.
    moved = {a: [x for x in tracks[a] if int(x.attrib["frame"]) >= at],
             b: [x for x in tracks[b] if int(x.attrib["frame"]) >= at]}
    for src in (a, b):
        for box in moved[src]:
            tracks[src].remove(box)
    for src, dst in ((a, b), (b, a)):
        for box in moved[src]:
            tracks[dst].append(box)
    for t in (a, b):
        tracks[t][:] = sorted(tracks[t], key=lambda x: int(x.attrib["frame"]))
    swapped = tmp_path / "swapped.xml"
    swapped.write_bytes(etree.tostring(root, xml_declaration=True, encoding="utf-8"))
    report = import_cvat(store_copy, "herd", swapped)
    sampled = {s: f for f, s in video.source_frames.items()}
    frame = sampled[at]
    found = {(s.cvat_track_id, s.frame, s.from_track, s.to_track) for s in report.switches}
    assert (a, frame, a, b) in found and (b, frame, b, a) in found
    assert any(f"identity switch in their track {a} at frame {frame}" in line
               for line in report.lines())
    # The edit names the store, so that a person can run it as printed.
    assert f"wildlift edit split --store {store_copy} herd {a} {frame}" in report.edits


@pytest.mark.slow
def test_wrong_input_is_one_line_and_writes_nothing(store_copy, exported, tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<annotations><track")
    wrong_size = tmp_path / "size.xml"
    wrong_size.write_text(exported.read_text().replace("<width>320</width>",
                                                       "<width>5472</width>"))
    past = tmp_path / "past.xml"
    past.write_text(exported.read_text().replace('<box frame="', '<box frame="9', 1))
    kabr = Path(__file__).parents[1] / "data" / "kabr" / "DETECTOR1_DJI_tracks.xml"
    before = _head(store_copy)
    cases = [
        ([str(tmp_path / "missing.xml")], "no such file"),
        ([str(kabr)], "42 boxes lie wholly outside the 320x180 frames of 'herd'"),
        ([str(bad)], "not well-formed XML"),
        ([str(wrong_size)], "original_size 5472x180"),
        ([str(past)], "past the end"),
    ]
    for args, message in cases:
        result = CliRunner().invoke(main, ["import", "cvat", "--store", str(store_copy),
                                           "herd", *args])
        assert result.exit_code == 1, result.output
        assert message in result.stderr and result.stderr.count("\n") == 1, result.stderr
    result = CliRunner().invoke(main, ["import", "cvat", "--store", str(store_copy), "nope",
                                       str(exported)])
    assert result.exit_code == 1 and "not in the store" in result.stderr
    assert _head(store_copy) == before
    ok = CliRunner().invoke(main, ["import", "cvat", "--store", str(store_copy), "herd",
                                   str(exported)])
    assert ok.exit_code == 0, ok.output
    assert "0 disagreements" in ok.stdout and _head(store_copy) == before + 1


@pytest.mark.slow
def test_an_import_while_another_process_holds_the_store_goes_through_it(store_copy,
                                                                         exported):
    setup = f"""
        from pathlib import Path
        from wildlift.session import Session
        held = Session.hold(Path({str(store_copy)!r}))
        held.__enter__()
    """
    before = _head(store_copy)
    with holding(setup, "held.__exit__(None, None, None)") as holder:
        result = CliRunner().invoke(main, ["import", "cvat", "--store", str(store_copy),
                                           "herd", str(exported)])
        assert result.exit_code == 0, result.output
        assert result.stdout.strip().splitlines()[-1] == (
            f"the store is held by process {holder.pid}: the import was applied by it")
    assert _head(store_copy) == before + 1
