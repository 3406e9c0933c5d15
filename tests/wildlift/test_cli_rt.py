"""``wildlift ingest | reconstruct | segment | track`` through click's runner."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from wildlift.cli import main
from wildlift.sim import simulate


def run(*args: str, code: int = 0):
    result = CliRunner().invoke(main, list(args), catch_exceptions=False)
    assert result.exit_code == code, (result.stdout, result.stderr)
    return result


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight") / "f"
    simulate(out, "zebra-crossing", 1, frames=8, size=(160, 96))
    return out


def test_the_stage_runs_command_by_command(tmp_path, flight):
    store = str(tmp_path / "s")
    run("store", "init", "--store", store)
    out = run("ingest", "--store", store, str(flight / "video.mp4"), "--telemetry",
              str(flight / "video.SRT"), "--prompt", "zebra", "--video-id", "z").stdout
    assert out.startswith("z: ingest run ") and "8 frames, 8 cues, 8 matched" in out
    run("reconstruct", "--store", store, "z", "--backend", "synthetic", "--input", str(flight))
    out = run("segment", "--store", store, "z", "--backend", "precomputed", "--input",
              str(flight / "gsam2")).stdout
    assert "8 frames" in out and "detections" in out
    out = run("track", "--store", store, "z", "--scale-mode", "normalised").stdout
    assert "tracks" in out and len(out.strip().splitlines()) == 1
    rows = run("query", "--store", store, "--format", "json",
               "SELECT count(*) AS n FROM tracklets").stdout
    assert json.loads(rows)[0]["n"] >= 2
    # Evidence no track of 8 frames gathers: every detection stays, none with a track.
    run("track", "--store", store, "z", "--birth-evidence", "100")
    rows = json.loads(run("query", "--store", store, "--format", "json",
                          "SELECT track_id, dropped FROM detections").stdout)
    assert rows and all(r["track_id"] is None and r["dropped"] for r in rows)
    settings = json.loads(run("query", "--store", store, "--format", "json",
                              "SELECT settings FROM rt_runs WHERE stage = 'track' "
                              "ORDER BY global_position DESC LIMIT 1").stdout)[0]["settings"]
    assert json.loads(settings)["tracker"]["birth_evidence"] == 100.0
    run("track", "--store", store, "z", "--birth-evidence", "-1", code=2)
    run("track", "--store", store, "z", "--along-ray-weight", "0", code=2)
    # The paper's tracker, with one of its settings changed back.
    run("track", "--store", store, "z", "--paper", "--along-ray-weight", "0.25")
    settings = json.loads(run("query", "--store", store, "--format", "json",
                              "SELECT settings FROM rt_runs WHERE stage = 'track' "
                              "ORDER BY global_position DESC LIMIT 1").stdout)[0]["settings"]
    tracker = json.loads(settings)["tracker"]
    assert (tracker["along_ray_weight"], tracker["scale_mode"], tracker["birth_evidence"]) \
        == (0.25, "absolute", 0.0)


def test_telemetry_without_cues_is_one_line_and_writes_nothing(tmp_path, flight):
    store = str(tmp_path / "s")
    run("store", "init", "--store", store)
    junk = tmp_path / "junk.SRT"
    junk.write_text("not telemetry at all\n")
    result = run("ingest", "--store", store, str(flight / "video.mp4"), "--telemetry", str(junk),
                 code=1)
    assert len(result.stderr.strip().splitlines()) == 1 and "junk.SRT" in result.stderr
    rows = run("query", "--store", store, "--format", "json",
               "SELECT count(*) AS n FROM videos").stdout
    assert json.loads(rows)[0]["n"] == 0


@pytest.mark.parametrize("args, message", [
    (["track", "ghost"], "not in the store"),
    (["reconstruct", "ghost", "--backend", "precomputed"], "needs --input"),
    (["segment", "ghost", "--backend", "synthetic", "--input", "/nonexistent"], "scene.json"),
])
def test_bad_requests_are_one_line_errors(tmp_path, args, message):
    store = str(tmp_path / "s")
    run("store", "init", "--store", store)
    result = run(args[0], "--store", store, *args[1:], code=1)
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_unknown_backends_are_usage_errors(tmp_path):
    result = run("reconstruct", "--store", str(tmp_path), "v", "--backend", "colmap", code=2)
    assert "colmap" in result.stderr


def _videos(store: str) -> list[dict]:
    return json.loads(run("query", "--store", store, "--format", "json",
                          "SELECT video_id, path, sha256 FROM videos ORDER BY 1").stdout)


def test_another_file_under_a_known_id_is_refused_unless_replaced(tmp_path, flight):
    store = str(tmp_path / "s")
    run("store", "init", "--store", store)
    run("ingest", "--store", store, str(flight / "video.mp4"), "--video-id", "z")
    other = tmp_path / "second" / "video.mp4"
    other.parent.mkdir()
    other.write_bytes((flight / "video.mp4").read_bytes() + b"\0")  # another file
    before = _videos(store)
    result = run("ingest", "--store", store, str(other), "--video-id", "z", code=1)
    assert "video id 'z' is already" in result.stderr and "--replace" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and _videos(store) == before
    run("ingest", "--store", store, str(other), "--video-id", "z", "--replace")
    assert [v["path"] for v in _videos(store)] == [str(other.resolve())]
    replaced = json.loads(run("query", "--store", store, "--format", "json",
                              "SELECT payload FROM events WHERE event_type = 'VideoReplaced'"
                              ).stdout)
    assert len(replaced) == 1 and json.loads(replaced[0]["payload"])["previous_sha256"] == (
        before[0]["sha256"])
    # The same file again under its id is a re-ingest, not a replacement.
    run("ingest", "--store", store, str(other), "--video-id", "z")


def test_default_video_ids_do_not_collide(tmp_path, flight):
    store = str(tmp_path / "s")
    run("store", "init", "--store", store)
    other = tmp_path / "second" / "video.mp4"
    other.parent.mkdir()
    other.write_bytes((flight / "video.mp4").read_bytes() + b"\0")
    first = run("ingest", "--store", store, str(flight / "video.mp4")).stdout
    second = run("ingest", "--store", store, str(other)).stdout
    again = run("ingest", "--store", store, str(other)).stdout
    ids = [v["video_id"] for v in _videos(store)]
    assert first.startswith("video: ") and len(ids) == 2 and ids[0] == "video"
    assert ids[1].startswith("video-") and len(ids[1]) == len("video-") + 8
    assert second.startswith(f"{ids[1]}: ") and again.startswith(f"{ids[1]}: ")


def _cut_srt(flight, tmp_path, keep: int):
    """The flight's SRT with only its first ``keep`` cues."""
    blocks = (flight / "video.SRT").read_text().strip().split("\n\n")
    cut = tmp_path / f"cut{keep}.SRT"
    cut.write_text("\n\n".join(blocks[:keep]) + "\n")
    return cut


def test_telemetry_for_part_of_the_video_is_named_and_refused_under_the_share(tmp_path,
                                                                              flight):
    store = str(tmp_path / "s")
    run("store", "init", "--store", store)
    video = str(flight / "video.mp4")
    result = run("ingest", "--store", store, video, "--telemetry",
                 str(_cut_srt(flight, tmp_path, 3)), code=1)
    message = result.stderr.strip()
    # The 4th frame is within half a cue spacing of the 3rd cue's end, so it matches it.
    assert len(message.splitlines()) == 1 and "only 4 of the 8 frames" in message
    assert "frames 4-7 have none" in message and "--partial-telemetry" in message
    assert _videos(store) == []
    result = run("ingest", "--store", store, video, "--telemetry",
                 str(_cut_srt(flight, tmp_path, 3)), "--partial-telemetry")
    assert "4 matched" in result.stdout
    assert result.stderr.startswith("warning: ") and "frames 4-7 have none" in result.stderr
    frames = json.loads(run("query", "--store", store, "--format", "json",
                            "SELECT count(gimbal_pitch) AS n FROM frames").stdout)
    assert frames == [{"n": 4}]


def test_the_refusal_share_is_the_one_the_help_states():
    from wildlift.rt.service import TELEMETRY_MIN_SHARE

    for command in ("ingest", "run"):
        text = " ".join(run(command, "--help").stdout.split())
        assert f"under {TELEMETRY_MIN_SHARE:.0%}".replace("%", " %") in text


def test_ingesting_a_video_again_after_later_stages_is_refused_unless_replaced(tmp_path,
                                                                               flight):
    store = str(tmp_path / "s")
    run("store", "init", "--store", store)
    run("ingest", "--store", store, str(flight / "video.mp4"), "--video-id", "z")
    run("ingest", "--store", store, str(flight / "video.mp4"), "--video-id", "z")  # nothing yet
    run("reconstruct", "--store", store, "z", "--backend", "synthetic", "--input", str(flight))
    cameras = "SELECT count(cam2world) AS n FROM frames"
    result = run("ingest", "--store", store, str(flight / "video.mp4"), "--video-id", "z",
                 code=1)
    assert result.stderr.strip() == (
        "Error: video 'z' is already ingested and has its reconstruct runs; ingesting it "
        "again clears them from the views (their events stay): pass --replace to start it "
        "over, or use `wildlift run`, which reruns what follows")
    assert json.loads(run("query", "--store", store, "--format", "json", cameras).stdout) == [
        {"n": 8}]
    run("ingest", "--store", store, str(flight / "video.mp4"), "--video-id", "z", "--replace")
    assert json.loads(run("query", "--store", store, "--format", "json", cameras).stdout) == [
        {"n": 0}]
