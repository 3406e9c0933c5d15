from __future__ import annotations

import json

import pytest

from wildlift import reads
from wildlift.service import open_for_reading
from wildlift.session import Session
from wildlift.sim.archive import ArchiveSize, flight_id, make_archive

SIZE = ArchiveSize(flights=2, frames=30, animals=3, edits=8)


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    path = tmp_path_factory.mktemp("archive") / "store"
    return path, make_archive(path, SIZE, seed=3)


def _one(store, sql, params=()):
    with open_for_reading(store) as opened:
        return opened.query(sql, list(params)).to_pylist()


def test_every_view_holds_the_archive_s_size(archive):
    store, report = archive
    assert report.videos == [flight_id(0), flight_id(1)]
    counts = _one(store, """SELECT
        (SELECT count(*) FROM boxes) AS boxes, (SELECT count(*) FROM detections) AS dets,
        (SELECT count(*) FROM frames WHERE cam2world IS NOT NULL) AS frames,
        (SELECT count(*) FROM coverage) AS coverage,
        (SELECT count(*) FROM face_visibility) AS faces,
        (SELECT count(*) FROM history) AS history,
        (SELECT count(*) FROM events) AS events""")[0]
    assert counts == {"boxes": SIZE.boxes, "dets": SIZE.boxes,
                      "frames": SIZE.flights * SIZE.frames,
                      "coverage": SIZE.flights * SIZE.animals, "faces": SIZE.boxes * 5,
                      "history": SIZE.flights * SIZE.edits, "events": report.events}
    # Per flight: ingest 2, three events per frame and one per stage run, two per animal,
    # and the edits.
    assert report.events == SIZE.flights * (2 + 3 * SIZE.frames + 3 + 2 * SIZE.animals + 2
                                            + SIZE.edits)


def test_flights_read_as_a_real_run_s(archive):
    store, _ = archive
    session = Session.open(store)
    video = reads.video(session, flight_id(1))
    assert len(video.frames) == SIZE.frames
    actors = {r["actor"] for r in _one(store, "SELECT DISTINCT actor FROM events")}
    assert {"user:archive"} < actors and any(a.startswith("pipeline:fit@") for a in actors)
    # Every edit went in at its track's version: one commit per edit, versions 1, 2, ...
    versions = _one(store, "SELECT stream_id, list(stream_version ORDER BY stream_version) "
                           "AS v FROM events WHERE stream_id LIKE 'track:%' GROUP BY 1")
    assert versions and all(r["v"] == list(range(1, len(r["v"]) + 1)) for r in versions)
    grade_a = _one(store, "SELECT count(*) AS n FROM face_visibility WHERE face = 'left' AND "
                          "grade = 'A'")[0]["n"]
    assert 0 < grade_a < SIZE.boxes


def test_a_flights_fit_is_the_same_whatever_the_archives_size(tmp_path, archive):
    _, report = archive
    again = make_archive(tmp_path / "again", ArchiveSize(flights=1, frames=30, animals=3,
                                                         edits=8), seed=3)
    payloads = [
        [json.loads(r["payload"]) for r in _one(path, "SELECT payload FROM events WHERE "
                                                      "stream_id = 'video:flight0000' AND "
                                                      "event_type = 'BoxesFitted' ORDER BY "
                                                      "global_position")]
        for path in (archive[0], tmp_path / "again")]
    strip = [[{k: v for k, v in p.items() if not k.endswith("run_id")} for p in ps]
             for ps in payloads]
    assert strip[0] == strip[1] and len(strip[0]) == SIZE.animals
    assert again.events == report.events // SIZE.flights


@pytest.mark.parametrize("kwargs", [{"flights": 0}, {"flights": 1, "frames": 1},
                                    {"flights": 1, "animals": 0}, {"flights": 1, "edits": -1}])
def test_an_empty_archive_is_refused(kwargs):
    with pytest.raises(ValueError, match="at least one flight"):
        ArchiveSize(**kwargs)


def test_the_footage_has_every_frame_of_a_flight(archive):
    from wildlift.rt.video import read_frames

    store, _ = archive
    video = reads.video(Session.open(store), flight_id(0))
    decoded = list(read_frames(video.path, video.frames))
    assert len(decoded) == SIZE.frames and decoded[0].rgb.shape[:2] == (288, 512)
