"""The bad-input matrix: every case is refused with one clear line, the right error class,
the place it applies (file, line, frame), a non-zero exit, and the store as it was.

Each case runs a real command through click's runner on a copy of one store that holds a
simulated flight through every stage; the store's log head and row counts are compared
before and after.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from support.reliability import record
from support.sim import fitted_store

from store import NotAStoreError, ReadOnlyQueryError, SchemaError, StoreFormatError
from wildlift import service
from wildlift.annotate.fit import fit_obb
from wildlift.cli import main
from wildlift.errors import InputError, TelemetryError
from wildlift.rt import service as rt
from wildlift.rt.backends import reconstruction_backend, segmentation_backend
from wildlift.sim import simulate

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight") / "f"
    simulate(out, "zebra-crossing", 0, frames=6, size=(256, 144))
    return out


@pytest.fixture(scope="module")
def base(tmp_path_factory, flight):
    store = tmp_path_factory.mktemp("base") / "s"
    fitted_store(flight, store, "v")
    return store


@pytest.fixture
def store(base, tmp_path):
    copy = tmp_path / "s"
    shutil.copytree(base, copy)
    return copy


def _state(store: Path) -> tuple:
    with service.open_for_reading(store) as opened:
        counts = opened.query("SELECT (SELECT count(*) FROM events) AS e, (SELECT count(*) "
                              "FROM boxes) AS b, (SELECT count(*) FROM detections) AS d"
                              ).to_pylist()[0]
        return opened.head_position(), tuple(counts.values())


def _refused(args: list[str], *, store: Path | None, expect: str, case: str) -> str:
    """Run the command; it must fail in one line mentioning ``expect`` (a regex) and leave
    ``store`` as it was. Returns the line."""
    before = _state(store) if store is not None else None
    result = CliRunner().invoke(main, args)
    line = result.output.strip()
    assert result.exit_code != 0, f"{case}: exit 0\n{result.output}"
    assert not isinstance(result.exception, SystemExit) or result.exit_code in (1, 2)
    assert "Traceback" not in result.output, f"{case}: a traceback\n{result.output}"
    assert len(line.splitlines()) == 1, f"{case}: not one line\n{result.output}"
    assert re.search(expect, line), f"{case}: {line!r} does not say {expect!r}"
    if store is not None:
        assert _state(store) == before, f"{case}: the store changed"
    record("bad input", case, via="CLI", exit_code=result.exit_code, message=line[:160],
           store_unchanged=store is not None)
    return line


def _raises(error: type[Exception], call, expect: str, case: str) -> None:  # noqa: ANN001
    with pytest.raises(error, match=expect) as raised:
        call()
    record("bad input", case, via="API", error=type(raised.value).__name__)


# --- videos -------------------------------------------------------------------------------


def _video_variants(flight: Path, out: Path) -> dict[str, Path]:
    data = (flight / "video.mp4").read_bytes()
    moov = data.find(b"moov") - 4
    frames = data[44:moov]  # the mdat payload of our own writer's files
    variants = {
        "truncated MP4": data[: len(data) // 2],
        "corrupt MP4 (half its frames zeroed)": data[:44] + frames[: len(frames) // 2]
        + bytes(len(frames) - len(frames) // 2) + data[moov:],
        "zero-frame video (every frame zeroed)": data[:44] + bytes(len(frames)) + data[moov:],
        "not a video at all": b"this is not an mp4\n" * 100,
        "empty file": b"",
    }
    paths = {}
    for i, (name, content) in enumerate(variants.items()):
        paths[name] = out / f"bad{i}.mp4"
        paths[name].write_bytes(content)
    return paths


def test_bad_videos(store, flight, tmp_path):
    for case, path in _video_variants(flight, tmp_path).items():
        _refused(["ingest", "--store", str(store), str(path), "--prompt", "zebra",
                  "--video-id", "w"], store=store, expect=re.escape(str(path)), case=case)
        _raises(InputError, lambda p=path: rt.ingest(store, p, prompt=["zebra"]),
                re.escape(str(path)), case)


# --- telemetry ----------------------------------------------------------------------------


def _shifted_srt(flight: Path, out: Path) -> Path:
    """The flight's SRT an hour later: well formed, but for another video."""
    def later(match: re.Match) -> str:
        h, m, s, ms = map(int, match.groups())
        return f"{h + 1:02d}:{m:02d}:{s:02d},{ms:03d}"

    text = re.sub(r"(\d\d):(\d\d):(\d\d),(\d\d\d)", later, (flight / "video.SRT").read_text())
    path = out / "other.SRT"
    path.write_text(text)
    return path


def test_bad_telemetry(store, flight, tmp_path):
    video = str(flight / "video.mp4")
    other = _shifted_srt(flight, tmp_path)
    garbage = tmp_path / "garbage.SRT"
    garbage.write_text("1\nthis is not\na DJI subtitle file at all\n\n" * 50)
    binary = tmp_path / "binary.SRT"
    binary.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 4096, np.uint8)))
    huge = tmp_path / "huge.SRT"
    huge.write_text("1\n00:00:00,000 --> 00:00:00,033\n" + "x" * 5_000_000 + "\n\n")
    for case, path, expect in (
            ("telemetry that matches no frame", other, "none of its .* cues"),
            ("SRT with garbage", garbage, re.escape(str(garbage))),
            ("SRT of binary bytes", binary, re.escape(str(binary))),
            ("SRT with a 5 MB line", huge, re.escape(str(huge)))):
        line = _refused(["ingest", "--store", str(store), video, "--telemetry", str(path),
                         "--prompt", "zebra", "--video-id", "w"], store=store, expect=expect,
                        case=case)
        assert len(line) < 400
        _raises(TelemetryError, lambda p=path: rt.ingest(store, flight / "video.mp4",
                                                         telemetry=p, prompt=["zebra"]),
                re.escape(str(path)), case)


# --- pointmaps ------------------------------------------------------------------------------


def _cut3r_copy(flight: Path, out: Path) -> Path:
    copy = out / "cut3r"
    shutil.copytree(flight / "cut3r", copy)
    return copy


def _reconstruct_refused(store: Path, folder: Path, expect: str, case: str) -> None:
    _refused(["reconstruct", "--store", str(store), "v", "--backend", "precomputed",
              "--input", str(folder)], store=store, expect=expect, case=case)
    _raises(InputError, lambda: rt.reconstruct(store, "v", reconstruction_backend(
        "precomputed", input_dir=folder)), expect, case)


def test_bad_pointmaps(store, flight, tmp_path):
    nan_pose = _cut3r_copy(flight, tmp_path / "a")
    camera = dict(np.load(nan_pose / "camera" / "000002.npz"))
    camera["pose"] = np.full((4, 4), np.nan)
    np.savez(nan_pose / "camera" / "000002.npz", **camera)
    _reconstruct_refused(store, nan_pose, "view 000002 .*not finite", "pointmap pose of NaN")

    inf_k = _cut3r_copy(flight, tmp_path / "b")
    camera = dict(np.load(inf_k / "camera" / "000001.npz"))
    camera["intrinsics"] = np.where(camera["intrinsics"] != 0, np.inf, 0.0)
    np.savez(inf_k / "camera" / "000001.npz", **camera)
    _reconstruct_refused(store, inf_k, "view 000001 .*not finite", "pointmap intrinsics of inf")

    shape = _cut3r_copy(flight, tmp_path / "c")
    depth = np.load(shape / "depth" / "000003.npy")
    np.save(shape / "depth" / "000003.npy", depth[:-1])
    _reconstruct_refused(store, shape, "view 000003 has depth", "pointmap of the wrong shape")

    fewer = _cut3r_copy(flight, tmp_path / "d")
    for part in ("camera", "depth", "conf"):
        for path in (fewer / part).glob("000005.*"):
            path.unlink()
    _reconstruct_refused(store, fewer, "5", "fewer pointmaps than frames")


# --- masks ----------------------------------------------------------------------------------


def _gsam2_copy(flight: Path, out: Path, edit) -> Path:  # noqa: ANN001
    copy = out / "gsam2"
    shutil.copytree(flight / "gsam2", copy)
    path = copy / "000002_results.json"
    document = json.loads(path.read_text())
    edit(document["annotations"][0])
    path.write_text(json.dumps(document))
    return copy


def test_bad_masks(store, flight, tmp_path):
    def wrong_size(a):
        a["segmentation"]["size"] = [10, 10]

    def empty(a):
        a["segmentation"]["counts"] = [a["segmentation"]["size"][0]
                                       * a["segmentation"]["size"][1]]

    def invalid(a):
        a["segmentation"]["counts"] = "\x7f\x7f not run lengths"

    for i, (case, edit, expect) in enumerate((
            ("mask of the wrong size", wrong_size, r"000002_results.json: annotation 0: mask "
                                                    r"size \[10, 10\]"),
            ("empty mask", empty, "frame 2: detection 0 has an empty mask"),
            ("invalid RLE", invalid, "000002_results.json"))):
        folder = _gsam2_copy(flight, tmp_path / str(i), edit)
        _refused(["segment", "--store", str(store), "v", "--backend", "precomputed",
                  "--input", str(folder)], store=store, expect=expect, case=case)
        _raises(InputError, lambda f=folder: rt.segment(store, "v", segmentation_backend(
            "precomputed", input_dir=f)), expect, case)


# --- clusters -------------------------------------------------------------------------------


def test_clusters_pca_cannot_box():
    rng = np.random.default_rng(0)
    up = np.array([0.0, 0.0, 1.0])
    for n in (0, 1, 2, 3):
        _raises(InputError, lambda n=n: fit_obb(rng.normal(size=(n, 3)), up), "at least 4",
                f"cluster of {n} points")
    line = np.outer(np.linspace(0, 5, 50), [1.0, 0.5, 0.0])
    _raises(InputError, lambda: fit_obb(line, up), "collinear", "collinear cluster")
    plane = np.column_stack([rng.uniform(0, 3, 200), rng.uniform(0, 2, 200), np.zeros(200)])
    _raises(InputError, lambda: fit_obb(plane, up), "thickness|flat|planar", "planar cluster")
    nan = rng.normal(size=(20, 3))
    nan[3, 1] = np.nan
    _raises(InputError, lambda: fit_obb(nan, up), "NaN|finite", "cluster with NaN")


# --- prompts, edits, SQL ------------------------------------------------------------------


def test_unknown_or_malformed_species_prompts(store, flight):
    _refused(["segment", "--store", str(store), "v", "--backend", "synthetic", "--input",
              str(flight), "--prompt", "unicorn"], store=store, expect="no unicorn found",
             case="species prompt that names no animal in the footage")
    _refused(["ingest", "--store", str(store), str(flight / "video.mp4"), "--prompt",
              "zebra; DROP TABLE events", "--video-id", "w"], store=store,
             expect="not a species name", case="species prompt that is not a name")


def test_edits_naming_what_does_not_exist(store):
    with service.open_for_reading(store) as opened:
        track = opened.query("SELECT min(track_id) AS t FROM boxes").to_pylist()[0]["t"]
    for case, args, expect in (
            ("edit of a track that does not exist",
             ["edit", "set-box", "--store", str(store), "v", "999", "0", "--center", "1,2,3"],
             "track 999"),
            ("edit of a frame that does not exist",
             ["edit", "set-box", "--store", str(store), "v", str(track), "99999", "--center",
              "1,2,3"], "no frame 99999"),
            ("review of a video that does not exist",
             ["edit", "accept", "--store", str(store), "nope", str(track), "0"],
             "video 'nope' is not in the store \\(it has v\\)"),
            ("history of a video that does not exist",
             ["history", "--store", str(store), "--video", "nope"], "not in the store"),
            ("annotation tool for a video that does not exist",
             ["annotate", "--store", str(store), "nope", "--port", "0"], "not in the store"),
            ("keyframe of a track that does not exist",
             ["edit", "keyframe", "--store", str(store), "v", "999", "0"], "track 999")):
        _refused(args, store=store, expect=expect, case=case)


def test_merges_that_would_drop_boxes_and_splits_that_make_nothing(store):
    with service.open_for_reading(store) as opened:
        a, b = [r["track_id"] for r in opened.query(
            "SELECT x.track_id FROM (SELECT DISTINCT track_id FROM boxes) x ORDER BY 1 LIMIT 2"
        ).to_pylist()]
        first = opened.query("SELECT min(frame) AS f FROM boxes WHERE track_id = ?",
                             [a]).to_pylist()[0]["f"]
    for case, args, expect in (
            ("merge of two tracks that share frames",
             ["edit", "merge", "--store", str(store), "v", str(a), str(b)],
             "both have a box at .* frames .*--prefer"),
            ("merge preferring a third track",
             ["edit", "merge", "--store", str(store), "v", str(a), str(b), "--prefer", "999"],
             "give one of the two tracks"),
            ("merge of a track with itself",
             ["edit", "merge", "--store", str(store), "v", str(a), str(a)], "itself"),
            ("split at a track's first frame",
             ["edit", "split", "--store", str(store), "v", str(a), str(first)],
             "split after it")):
        _refused(args, store=store, expect=expect, case=case)


def test_another_file_or_another_flights_telemetry_for_a_known_video(store, flight,
                                                                     tmp_path):
    other = tmp_path / "video.mp4"
    other.write_bytes((flight / "video.mp4").read_bytes() + b"\0")
    _refused(["ingest", "--store", str(store), str(other), "--video-id", "v"], store=store,
             expect="video id 'v' is already .*--replace",
             case="another file under a known video id")
    _raises(InputError, lambda: rt.ingest(store, other, video_id="v"), "--replace",
            "another file under a known video id")
    blocks = (flight / "video.SRT").read_text().strip().split("\n\n")
    cut = tmp_path / "cut.SRT"
    cut.write_text("\n\n".join(blocks[:2]) + "\n")
    _refused(["ingest", "--store", str(store), str(flight / "video.mp4"), "--telemetry",
              str(cut), "--video-id", "w"], store=store,
             expect="only 3 of the 6 frames .* frames 3-5 have none.*--partial-telemetry",
             case="telemetry for part of the video")
    _refused(["ingest", "--store", str(store), str(flight / "video.mp4"), "--video-id", "v"],
             store=store, expect="already ingested and has its .* runs.*--replace",
             case="the same video again after later stages ran on it")
    real = tmp_path / "card" / "DJI_0001.MP4"
    real.parent.mkdir()
    real.write_bytes((flight / "video.mp4").read_bytes())
    _refused(["run", "--store", str(store), str(real), "--prompt", "zebra"], store=store,
             expect="not a `wildlift sim` flight.*--reconstruct cut3r",
             case="real footage run with no backend named")


def test_sql_that_writes_or_reads_files(store):
    for case, sql in (("SQL that deletes", "DELETE FROM events"),
                      ("SQL that writes a file", "COPY events TO '/tmp/x.csv'"),
                      ("SQL that attaches a database", "ATTACH '/tmp/x.duckdb'"),
                      ("SQL hiding a write after a read", "SELECT 1; DROP TABLE events"),
                      ("SQL that reads the machine's files",
                       "SELECT * FROM read_text('/etc/hostname')")):
        _refused(["query", "--store", str(store), sql], store=store,
                 expect="not allowed|one statement", case=case)
    _refused(["query", "--store", str(store), "SELECT left FROM face_labels"], store=store,
             expect='quote "left" to name a column', case="SQL naming a keyword column bare")
    with service.open_for_reading(store) as opened:
        _raises(ReadOnlyQueryError, lambda o=opened: o.query("UPDATE events SET payload = '{}'"),
                "not allowed", "SQL that updates (Python API)")


# --- exports --------------------------------------------------------------------------------


def test_export_options_that_name_no_policy_or_no_column(store, tmp_path):
    for case, args, expect in (
            ("an export's --unlabelled that is no policy",
             ["export", "kitti", "--store", str(store), str(tmp_path / "k"), "--unlabelled",
              "sometimes"], "--unlabelled 'sometimes': expected one of ignore, skip-frame"),
            ("a catalog --where naming no column",
             ["export", "catalog", "--store", str(store), str(tmp_path / "c"), "--where",
              "b.no_such_column = 1"], "no_such_column"),
            ("a catalog --where of two statements",
             ["export", "catalog", "--store", str(store), str(tmp_path / "d"), "--where",
              "1 = 1; DROP TABLE boxes"], "one SQL predicate")):
        _refused(args, store=store, expect=expect, case=case)
        assert not (tmp_path / args[4]).exists(), f"{case}: the export folder was written"
    from exporters.catalog import export_catalog
    from exporters.kitti import export_kitti
    from exporters.source import ExportSet

    _raises(InputError, lambda: export_kitti(ExportSet([], 0), tmp_path / "e", store_path=store,
                                             unlabelled="sometimes"),
            "--unlabelled", "an export's --unlabelled that is no policy")
    _raises(InputError, lambda: export_catalog(store, tmp_path / "f", where="1; 2"),
            "one SQL predicate", "a catalog --where of two statements")
    assert not (tmp_path / "e").exists() and not (tmp_path / "f").exists()


# --- stores ---------------------------------------------------------------------------------


def test_folders_that_are_not_stores(tmp_path, base):
    empty = tmp_path / "empty"
    empty.mkdir()
    listed = tmp_path / "listed"
    shutil.copytree(base, listed)
    (listed / "store.json").write_text("[1, 2, 3]")
    wordy = tmp_path / "wordy"
    shutil.copytree(base, wordy)
    (wordy / "store.json").write_text(json.dumps({"format": "event-store",
                                                  "format_version": "abc"}))
    lost = tmp_path / "lost"
    shutil.copytree(base, lost)
    (lost / "events.duckdb").unlink()
    future = tmp_path / "future"
    shutil.copytree(base, future)
    marker = json.loads((future / "store.json").read_text())
    (future / "store.json").write_text(json.dumps({**marker, "format_version": 99}))
    for case, folder, expect, error in (
            ("a folder that is not a store", empty, "not an event store", NotAStoreError),
            ("a store marker that is not an object", listed, "not an event store",
             NotAStoreError),
            ("a store marker with a wordy version", wordy, "damaged", NotAStoreError),
            ("a store whose log was deleted", lost, "no events.duckdb", NotAStoreError),
            ("a store format from the future", future, "newer than this program",
             StoreFormatError)):
        _refused(["query", "--store", str(folder), "SELECT 1"], store=None, expect=expect,
                 case=case)
        _raises(error, lambda f=folder: service.open_store(f).close(), expect, case)
    assert not (lost / "events.duckdb").exists(), "a lost log was replaced by an empty one"


def test_an_event_schema_version_from_the_future(store, tmp_path):
    line = json.dumps({"event_type": "NoteAdded", "schema_version": 99,
                       "payload": {"video_id": "v", "text": "from the future"}})
    path = tmp_path / "future.jsonl"
    path.write_text(line + "\n")
    _refused(["store", "append", "--store", str(store), "--stream", "video:v", str(path)],
             store=store,
             expect="99|version", case="an event schema version from the future")
    with service.open_store(store) as opened:
        from store import NewEvent

        _raises(SchemaError, lambda: opened.append("video:v", [NewEvent(
            event_type="NoteAdded", schema_version=99, payload={"video_id": "v", "text": "x"})]),
            "99|version", "an event schema version from the future (Python API)")
