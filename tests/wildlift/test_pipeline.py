"""``wildlift.pipeline.run_video`` and ``wildlift run``: every stage in order, each skipped
when its latest run had the same inputs and settings."""

from __future__ import annotations

import shutil

import pytest
from click.testing import CliRunner

from wildlift import pipeline, service
from wildlift.annotate.track_fit import FitSettings
from wildlift.cli.run_commands import STAGE_NAMES, run
from wildlift.errors import InputError
from wildlift.pipeline import STAGES, PipelineSettings, RunReport, StageReport, run_video
from wildlift.rt.stitch import StitchConfig
from wildlift.rt.track import TrackerConfig
from wildlift.session import Session
from wildlift.sim import simulate
from wildlift.viewpoint.service import ViewpointSettings


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight") / "f"
    simulate(out, "zebra-crossing", 0, frames=12, size=(320, 180))
    return out


def _run(store, flight, prompt=("zebra",), **kwargs) -> RunReport:
    return run_video(store, flight / "video.mp4", prompt=prompt,
                     telemetry=flight / "video.SRT", video_id="z",
                     reconstruct_options={"input_dir": flight, "seed": 0},
                     segment_options={"input_dir": flight, "seed": 0}, **kwargs)


def _head(store) -> int:
    with service.open_for_reading(store) as opened:
        return opened.head_position()


def _count(store, sql: str) -> int:
    with service.open_for_reading(store) as opened:
        return opened.query(sql).to_pylist()[0]["n"]


def _runs(report: RunReport) -> dict[str, str | None]:
    return {s.stage: s.run_id for s in report.stages}


@pytest.fixture(scope="module")
def first(tmp_path_factory, flight):
    """A store the whole pipeline has run into once, and its report."""
    store = tmp_path_factory.mktemp("store") / "s"
    return store, _run(store, flight)


def _copy(first, tmp_path):
    store = tmp_path / "s"
    shutil.copytree(first[0], store)
    return store


def test_the_cli_names_the_pipelines_stages():
    assert STAGE_NAMES == STAGES


@pytest.mark.slow
def test_a_first_run_runs_every_stage_and_fills_the_views(first):
    store, report = first
    assert [s.stage for s in report.stages] == list(STAGES)
    assert all(isinstance(s, StageReport) and s.status == "ran" and s.run_id
               for s in report.stages)
    assert report.video_id == "z" and report.ran == list(STAGES)
    assert "12 frames" in report.stage("ingest").detail
    assert "boxes on" in report.stage("fit").detail
    assert _count(store, "SELECT count(*) AS n FROM boxes WHERE video_id = 'z'") > 0
    assert _count(store, "SELECT count(*) AS n FROM face_visibility WHERE video_id = 'z'") > 0
    # Each stage's run is the one the views show.
    assert _count(store, "SELECT count(*) AS n FROM rt_runs") == 3
    assert len(report.table().rows) == len(STAGES)


@pytest.mark.slow
def test_a_second_identical_run_skips_every_stage_and_appends_nothing(first, flight,
                                                                      tmp_path):
    store = _copy(first, tmp_path)
    head = _head(store)
    again = _run(store, flight)
    assert [s.status for s in again.stages] == ["skipped"] * len(STAGES)
    assert _runs(again) == _runs(first[1])
    assert "same video and backend settings as run" in again.stage("reconstruct").detail
    assert _head(store) == head


@pytest.mark.slow
def test_forcing_fit_reruns_fit_stitch_and_viewpoints_only(first, flight, tmp_path):
    store = _copy(first, tmp_path)
    before = _runs(first[1])
    with service.open_for_reading(store) as opened:
        rt_runs = opened.query("SELECT run_id FROM rt_runs ORDER BY 1").to_pylist()
    report = _run(store, flight, force=["fit"])
    assert report.ran == ["fit", "stitch", "viewpoints"]
    after = _runs(report)
    assert all(after[s] == before[s] for s in STAGES[:4])
    assert all(after[s] != before[s] for s in ("fit", "stitch", "viewpoints"))
    assert report.stage("fit").detail.endswith("(forced)")
    with service.open_for_reading(store) as opened:
        assert opened.query("SELECT run_id FROM rt_runs ORDER BY 1").to_pylist() == rt_runs
    # And then it is up to date again.
    assert _run(store, flight).ran == []


def _boxes(store) -> list[dict]:
    with service.open_for_reading(store) as opened:
        return opened.query("SELECT track_id, frame, cx, cy, cz, l, w, h, qw, qx, qy, qz "
                            "FROM boxes ORDER BY track_id, frame").to_pylist()


def test_the_first_fit_knows_each_tracks_species_as_a_refit_does(first, flight, tmp_path):
    # The species' proportions and head cue come from the track's class; a tracker track
    # has its lineage row only once fitted, so the first fit must read the tracklet's.
    store = _copy(first, tmp_path)
    before = _boxes(store)
    _run(store, flight, force=["fit"])
    assert _boxes(store) == before


@pytest.mark.slow
def test_a_changed_segment_option_reruns_segment_and_everything_after(first, flight, tmp_path):
    store = _copy(first, tmp_path)
    report = run_video(store, flight / "video.mp4", prompt=["zebra"],
                       telemetry=flight / "video.SRT", video_id="z",
                       reconstruct_options={"input_dir": flight, "seed": 0},
                       segment_options={"input_dir": flight, "seed": 1})
    assert report.ran == ["segment", "track", "fit", "stitch", "viewpoints"]
    assert "backend settings changed since run" in report.stage("segment").detail
    assert report.stage("reconstruct").run_id == first[1].stage("reconstruct").run_id


@pytest.mark.slow
@pytest.mark.parametrize("change, ran, why", [
    ({"prompt": ["zebra", "giraffe"]}, STAGES[2:], "prompt changed"),
    ({"settings": PipelineSettings(tracker=TrackerConfig.paper())},
     STAGES[3:], "tracker settings changed"),
    ({"settings": PipelineSettings(depth_median=0)}, STAGES[4:], "fit settings changed"),
    ({"settings": PipelineSettings(fit=FitSettings(amodal=False))}, STAGES[4:],
     "fit settings changed"),
    ({"settings": PipelineSettings(stitch=StitchConfig(max_gap=50))}, STAGES[5:],
     "stitch settings changed"),
    ({"settings": PipelineSettings(viewpoints=ViewpointSettings(grid=4))}, STAGES[6:],
     "viewpoint settings changed"),
])
def test_a_changed_setting_reruns_its_stage_and_those_after(first, flight, tmp_path, change,
                                                            ran, why):
    store = _copy(first, tmp_path)
    report = _run(store, flight, **change)
    assert report.ran == list(ran)
    assert why in report.stage(ran[0]).detail


def test_stitching_off_is_skipped_and_keeps_its_links(first, flight, tmp_path):
    store = _copy(first, tmp_path)
    report = _run(store, flight, settings=PipelineSettings(stitch=None))
    assert report.stage("stitch").status == "skipped" and report.stage("stitch").detail == "off"
    assert report.ran == []


@pytest.mark.slow
def test_a_process_that_holds_the_store_lends_it_to_the_run(first, flight, tmp_path):
    store = _copy(first, tmp_path)
    with Session.hold(store) as held:
        assert _run(held, flight).ran == []
        assert _run(held, flight, force=["viewpoints"]).ran == ["viewpoints"]


@pytest.mark.slow
def test_an_edit_after_the_viewpoints_reruns_them(first, flight, tmp_path):
    from wildlift.annotate import service as annotate

    store = _copy(first, tmp_path)
    with service.open_for_reading(store) as opened:
        box = opened.query("SELECT track_id, frame FROM boxes WHERE video_id = 'z' "
                           "ORDER BY track_id, frame LIMIT 1").to_pylist()[0]
    annotate.keyframe(store, "z", box["track_id"], box["frame"], "full")
    report = _run(store, flight)
    assert report.ran == ["viewpoints"]


@pytest.mark.slow
def test_another_file_under_the_same_id_is_refused(first, flight, tmp_path):
    store = _copy(first, tmp_path)
    other = tmp_path / "other.mp4"
    other.write_bytes((flight / "video.mp4").read_bytes() + b"\0")
    head = _head(store)
    with pytest.raises(InputError, match="video id 'z' is"):
        run_video(store, other, prompt=["zebra"], video_id="z",
                  reconstruct_options={"input_dir": flight},
                  segment_options={"input_dir": flight})
    assert _head(store) == head


def test_an_unknown_stage_to_force_is_an_input_error(tmp_path, flight):
    with pytest.raises(InputError, match="unknown stage 'lift'") as error:
        run_video(tmp_path / "s", flight / "video.mp4", prompt=["zebra"], force=["lift"])
    assert "\n" not in str(error.value) and "ingest, reconstruct" in str(error.value)
    assert not (tmp_path / "s").exists()


def test_the_summary_table_has_a_row_per_stage():
    report = RunReport("v", [StageReport(s, "skipped", 0.0, f"r{i}", "[why]")
                             for i, s in enumerate(STAGES)])
    assert report.table().row_count == len(STAGES) and report.ran == []
    assert pipeline.fingerprint({"a": 1, "b": [1, 2]}) == pipeline.fingerprint({"b": [1, 2],
                                                                                "a": 1})


@pytest.mark.slow
def test_the_command_prints_every_stage_and_ends_with_the_video_id(tmp_path, flight):
    store = str(tmp_path / "s")
    args = ["--store", store, str(flight / "video.mp4"), "--telemetry",
            str(flight / "video.SRT"), "--prompt", "zebra", "--video-id", "z"]
    result = CliRunner().invoke(run, args, catch_exceptions=False)
    assert result.exit_code == 0, (result.stdout, result.stderr)
    for stage in STAGES:
        assert stage in result.stdout
    assert result.stdout.count(" ran ") >= len(STAGES)
    assert result.stdout.strip().splitlines()[-1] == "z"
    again = CliRunner().invoke(run, [*args, "--force", "viewpoints"], catch_exceptions=False)
    assert again.exit_code == 0, again.stderr
    assert again.stdout.count("skipped") >= 5 and "forced" in again.stdout


def test_the_command_reports_bad_requests_in_one_line(tmp_path, flight):
    result = CliRunner().invoke(run, ["--store", str(tmp_path / "s"), str(tmp_path / "no.mp4"),
                                      "--prompt", "zebra"])
    assert result.exit_code == 1 and "no such video file" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    result = CliRunner().invoke(run, ["--store", str(tmp_path / "s"), str(flight / "video.mp4"),
                                      "--prompt", "zebra", "--segment", "precomputed"])
    assert result.exit_code == 2 and "--segment-input" in result.stderr
    result = CliRunner().invoke(run, ["--help"])
    assert "Example:" in result.stdout and "wildlift run --store" in result.stdout


def test_backends_are_chosen_from_what_is_given(tmp_path, flight):
    real = tmp_path / "DJI_0068.MP4"
    real.write_bytes((flight / "video.mp4").read_bytes())

    def choose(stage, options, video, previous=None):
        return pipeline.choose_backend(stage, options, video, previous)[0]

    assert choose("reconstruct", {}, flight / "video.mp4") == "synthetic"
    assert choose("segment", {"input_dir": None}, flight / "video.mp4") == "synthetic"
    assert choose("reconstruct", {"input_dir": tmp_path}, real) == "precomputed"
    assert choose("reconstruct", {"input_dir": flight}, real) == "synthetic"
    assert choose("reconstruct", {"checkpoint": tmp_path / "c.pth"}, real) == "cut3r"
    assert choose("segment", {"models": tmp_path}, real) == "grounded-sam2"
    with pytest.raises(InputError, match="not a `wildlift sim` flight.*--reconstruct cut3r "
                                         "--cut3r-src CHECKOUT --checkpoint FILE"):
        choose("reconstruct", {}, real)
    with pytest.raises(InputError, match="--segment grounded-sam2 --models DIR"):
        choose("segment", {}, real)
    # A rerun of a video takes the backend and the options of its last run.
    previous = {"backend": "precomputed", "settings": '{"input": "/data/gsam2", "index": '
                                                      '"source_frame", "score": "..."}'}
    assert pipeline.choose_backend("segment", {"seed": 0}, real, previous) == (
        "precomputed", {"seed": 0, "input_dir": "/data/gsam2", "index": "source_frame"})


def test_real_footage_without_backends_is_told_what_to_pass(tmp_path, flight):
    real = tmp_path / "DJI_0068.MP4"
    real.write_bytes((flight / "video.mp4").read_bytes())
    result = CliRunner().invoke(run, ["--store", str(tmp_path / "s"), str(real),
                                      "--prompt", "zebra"])
    assert result.exit_code == 1 and len(result.stderr.strip().splitlines()) == 1
    assert "--reconstruct cut3r --cut3r-src" in result.stderr
    assert "--reconstruct precomputed --reconstruct-input" in result.stderr


@pytest.mark.slow
def test_a_second_flight_named_video_gets_an_id_of_its_own(tmp_path):
    store, flights = tmp_path / "s", [tmp_path / "a", tmp_path / "b"]
    for seed, folder in enumerate(flights):
        simulate(folder, "zebra-crossing", seed, frames=4, size=(160, 96))
    ids = [run_video(store, f / "video.mp4", prompt=["zebra"]).video_id for f in flights]
    assert ids[0] == "video" and ids[1].startswith("video-") and len(ids[1]) == 14
    assert _count(store, "SELECT count(DISTINCT sha256) AS n FROM videos") == 2
    again = run_video(store, flights[1] / "video.mp4", prompt=["zebra"])
    assert again.video_id == ids[1] and again.ran == []


@pytest.mark.slow
def test_a_rerun_of_real_footage_needs_no_backend_options_again(tmp_path, flight):
    real = tmp_path / "card" / "DJI_0068.MP4"
    real.parent.mkdir()
    real.write_bytes((flight / "video.mp4").read_bytes())
    store = tmp_path / "s"
    first = run_video(store, real, prompt=["zebra"], reconstruct="precomputed",
                      reconstruct_options={"input_dir": flight / "cut3r"},
                      segment="precomputed", segment_options={"input_dir": flight / "gsam2"})
    assert first.video_id == "DJI_0068" and len(first.ran) == len(STAGES)
    again = run_video(store, real, prompt=["zebra"], force=["fit"])
    assert again.ran == ["fit", "stitch", "viewpoints"]


@pytest.mark.slow
def test_a_new_tracking_run_warns_about_tracks_people_edited(first, flight, tmp_path):
    from wildlift.annotate import service as annotate

    store = _copy(first, tmp_path)
    with service.open_for_reading(store) as opened:
        track, frame = opened.query("SELECT track_id, frame FROM boxes ORDER BY 1, 2 LIMIT 1"
                                    ).to_pylist()[0].values()
    annotate.review(store, "z", track, frame, "accepted")
    assert _run(store, flight, force=["fit"]).warnings == []  # the same tracking run
    warnings = _run(store, flight, force=["track"]).warnings
    assert len(warnings) == 1 and f"tracks {track} of 'z' were edited on an earlier " \
        "tracking run" in warnings[0]
