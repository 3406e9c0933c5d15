"""The browser tool driven from Python: sessions, handles and the events they write.

One small simulated survey (zebra-herd, 14 frames at 320x180: ingest with the SRT, the
synthetic reconstruction and segmentation, tracking, the box fit) is held by this process
for the whole module, as ``wildlift annotate`` holds it. Sessions are made with
`AnnotationApp.session_for_tests` on the server's own GUI and scene; assigning a handle's
``.value`` runs its callbacks (viser calls them with ``client=None``), so a test clicks a
button with ``handle.value = True``. Each test edits tracks of its own; the merge and
split test takes the two highest track ids, which no other test touches.
"""

from __future__ import annotations

import asyncio
import dataclasses
import shutil
import time

import numpy as np
import pytest
import viser
from click.testing import CliRunner
from support.sim import fitted_store

from store import AppendBatch, write_segment
from wildlift.annotate import service as annotate
from wildlift.annotate.app import DASHES, MERGE_CHOICES, AnnotationApp
from wildlift.annotate.app.scene import box_edges
from wildlift.cli import app_commands, main
from wildlift.events import NoteAdded, track_stream, video_stream
from wildlift.registry import schema_registry
from wildlift.session import Session, default_actor
from wildlift.sim import simulate

VIDEO = "herd"
SHIFT = np.array([2500.0, -1800.0, 350.0])


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    work = tmp_path_factory.mktemp("annotate-app")
    flight, store = work / "flight", work / "store"
    simulate(flight, "zebra-herd", 0, frames=14, size=(320, 180))
    fitted_store(flight, store, VIDEO)
    spare = work / "spare-store"  # for the CLI, which holds a store of its own
    shutil.copytree(store, spare)
    return store, spare


@pytest.fixture(scope="module")
def app(built):
    store, _ = built
    with Session.hold(store) as held:
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        tool = AnnotationApp(held, VIDEO, server, poll_s=None)
        try:
            yield tool
        finally:
            tool.close()
            server.stop()


@pytest.fixture
def session(app):
    s = app.session_for_tests()
    yield s
    s.close()


def _query(app, sql: str, params=()) -> list[dict]:
    return app._query(sql, list(params))


def _n_events(app, stream: str | None = None) -> int:
    if stream is None:
        return app.head_now()
    return _query(app, "SELECT count(*) AS n FROM events WHERE stream_id = ?",
                  [stream])[0]["n"]


def _box(app, track: int, frame: int) -> dict:
    return _query(app, "SELECT * FROM boxes WHERE video_id = ? AND track_id = ? AND frame = ?",
                  [VIDEO, track, frame])[0]


def _frames_of(app, track: int) -> list[int]:
    return sorted(app.view.by_track[track])


def test_box_edges_colour_the_labelled_faces():
    segments, roles = box_edges(np.array([4.0, 2.0, 1.0]), "-x", "+z", dashed=False)
    assert segments.shape == (12, 2, 3)
    front = segments[roles == 0]
    assert len(front) == 4 and np.allclose(front[..., 0], -2.0)
    top = segments[roles == 1]  # the edge of both faces is the front's
    assert len(top) == 3 and np.allclose(top[..., 2], 0.5)
    dashed, dashed_roles = box_edges(np.ones(3), "+x", "+z", dashed=True)
    assert dashed.shape == (12 * DASHES, 2, 3) and (np.bincount(dashed_roles) % DASHES == 0).all()


@pytest.mark.slow
def test_frame_and_track_from_handles(app, session):
    frame = app.frames[3]
    session.handles["Frame"].value = frame
    assert session.frame == frame
    boxes = app.view.by_frame[frame]
    assert set(session.box_nodes) == {b.track_id for b in boxes}
    for b in boxes:
        assert session.box_nodes[b.track_id].text == f"track {b.track_id} · {b.source}"
    track = boxes[-1].track_id
    session.handles["Track"].value = str(track)
    assert session.track == track
    assert session.handles["Track"].options == tuple(str(t) for t in app.view.tracks)
    selected = session.markdown["Selected"].content
    assert f"track: {track}" in selected and f"frame: {frame}" in selected
    assert "source: auto" in selected and "version: 0" in selected
    assert session.handles["Length"].value == pytest.approx(boxes[-1].dims[0], abs=1e-3)
    session.handles["Next frame"].value = True
    assert session.frame == app.frames[4]
    session.previous_frame()
    assert session.frame == frame
    session.select_track(999)
    assert session.track == track and session.notices[-1][0] == "No such track"


def test_next_box_to_check_is_the_least_confident_unreviewed_one(app, session):
    waiting = [r for r in app.view.rows if r.source == "auto" and r.reviewed is None]
    assert waiting and all(r.confidence is not None and 0 <= r.confidence <= 1
                           for r in waiting)
    lowest = min(waiting, key=lambda r: (r.confidence, r.track_id, r.frame))
    session.handles["Next box to check"].value = True
    assert (session.track, session.frame) == (lowest.track_id, lowest.frame)
    assert f"fit confidence: {lowest.confidence:.2f}" in session.markdown["Selected"].content
    # The same order as the view's own column: the next box to check is a query away.
    first = _query(app, "SELECT track_id, frame FROM boxes WHERE video_id = ? AND source = "
                   "'auto' AND reviewed IS NULL ORDER BY confidence, track_id, frame LIMIT 1",
                   [VIDEO])[0]
    assert (first["track_id"], first["frame"]) == (lowest.track_id, lowest.frame)


@pytest.mark.slow
def test_play_steps_through_frames(app, session):
    session.set_frame(app.frames[0])
    session.handles["Play"].value = True
    deadline = time.monotonic() + 10.0
    while session.frame == app.frames[0] and time.monotonic() < deadline:
        time.sleep(0.02)
    session.handles["Play"].value = False
    assert session.frame != app.frames[0] and not session.playing
    assert session.handles["Frame"].value == session.frame


@pytest.mark.slow
def test_drag_end_appends_one_box_set(app, session):
    track, frame = 1, _frames_of(app, 1)[1]
    session.select_track(track)
    session.set_frame(frame)
    gizmo = session.nodes["gizmo"]
    before = app.view.box(track, frame)
    assert np.allclose(gizmo.position, before.center - app.origin)
    stream = track_stream(VIDEO, track)
    n, head = _n_events(app, stream), app.head_now()

    moved = before.center - app.origin + np.array([0.25, -0.1, 0.05])
    gizmo.position = moved  # as the browser moves it (assigning fires no callback)

    def drive(phase: str) -> None:
        event = viser.TransformControlsEvent(client=None, client_id=None, target=gizmo,
                                             phase=phase)
        asyncio.run(session.gizmo_callback(event))

    drive("start")
    drive("update")
    assert app.head_now() == head  # dragging writes nothing
    drive("end")
    assert _n_events(app, stream) == n + 1 and app.head_now() == head + 1
    row = _box(app, track, frame)
    assert np.allclose([row["cx"], row["cy"], row["cz"]], moved + app.origin)
    assert np.allclose([row["l"], row["w"], row["h"]], before.dims)
    assert row["source"] == "edited"
    last = _query(app, "SELECT event_type FROM events WHERE stream_id = ? ORDER BY "
                  "stream_version DESC LIMIT 1", [stream])[0]
    assert last["event_type"] == "BoxSet"
    assert session.versions[track] == app.view.versions[track]
    assert session.box_nodes[track].text == f"track {track} · edited"
    # The same through the session's own method.
    session.gizmo_event("update", moved + 1.0, before.quat)
    assert app.head_now() == head + 1


@pytest.mark.slow
def test_keyframes_two_apart_then_interpolate(app, session):
    chosen = None
    for track in (1, 2, 3, 4, 5):
        rows = app.view.by_track[track]
        for f in sorted(rows):
            window = [rows.get(f + i) for i in range(3)]
            if all(r is not None and r.source == "auto" and r.keyframe == "none"
                   for r in window):
                chosen = (track, f)
                break
        if chosen:
            break
    assert chosen, "the simulated track has no three consecutive boxes"
    track, first = chosen
    session.select_track(track)
    session.set_frame(first)
    session.handles["Keyframe (full)"].value = True
    assert _box(app, track, first)["keyframe"] == "full"
    session.set_frame(first + 2)
    session.handles["Interpolate"].value = True
    assert _box(app, track, first + 2)["keyframe"] == "full"
    assert _box(app, track, first + 1)["source"] == "interpolated"
    title, body = session.notices[-1]
    assert title == "Interpolated" and f"frames {first + 1} interpolate" in body
    session.set_frame(first + 1)
    nodes = session.box_nodes[track]
    assert nodes.text == f"track {track} · interpolated"
    assert len(nodes.edges.points) == 12 * DASHES  # dashed
    session.set_frame(first)
    assert session.box_nodes[track].edges.thickness > 2.0  # keyframes are thicker
    assert session.interpolate() is None  # nothing full before the first keyframe
    assert session.notices[-1][0] == "Interpolate refused"


@pytest.mark.slow
def test_label_faces(app, session):
    track, frame = 2, _frames_of(app, 2)[0]
    session.select_track(track)
    session.set_frame(frame)
    session.handles["Front face"].value = "-x"
    session.handles["Top face"].value = "+z"
    session.handles["Left face"].value = "-y"
    session.handles["Label faces"].value = True
    row = _query(app, 'SELECT front, top, "left", back, source FROM face_labels WHERE '
                 "video_id = ? AND track_id = ? AND frame = ?", [VIDEO, track, frame])[0]
    assert row == {"front": "-x", "top": "+z", "left": "-y", "back": "+x",
                   "source": "keyframe"}
    assert "front -x" in session.markdown["Selected"].content
    head = app.head_now()
    session.label_faces(front="+x", top="+z", left="-y")  # mirrored: refused
    assert app.head_now() == head and session.notices[-1][0] == "Edit refused"


@pytest.mark.slow
def test_accept_and_reject(app, session):
    track = 3
    accepted, rejected = _frames_of(app, track)[:2]
    session.select_track(track)
    session.set_frame(accepted)
    session.handles["Accept"].value = True
    session.set_frame(rejected)
    session.handles["Reject"].value = True
    assert _box(app, track, accepted)["reviewed"] == "accepted"
    assert _box(app, track, rejected)["reviewed"] == "rejected"
    assert "reviewed: rejected" in session.markdown["Selected"].content


@pytest.mark.slow
def test_new_dimensions_are_the_whole_tracks_by_default(app, session):
    track = 5
    frames = _frames_of(app, track)
    session.select_track(track)
    session.set_frame(frames[1])
    olds = {f: app.view.box(track, f) for f in frames}
    assert session.handles["Whole track"].value is True
    session.set_dimensions(3.0, 1.0, 1.5)
    assert all(np.allclose(app.view.box(track, f).dims, [3.0, 1.0, 1.5]) for f in frames)
    assert np.allclose(app.view.box(track, frames[-1]).center, olds[frames[-1]].center)
    session.undo()
    assert all(np.allclose(app.view.box(track, f).dims, olds[f].dims) for f in frames)


@pytest.mark.slow
def test_undo_compensates_and_deletes_nothing(app, session):
    track, frame = 4, _frames_of(app, 4)[2]
    session.select_track(track)
    session.set_frame(frame)
    old = app.view.box(track, frame)
    n_history = len(annotate.history(app.session, video_id=VIDEO, track_id=track,
                                     frame=frame))
    session.handles["Length"].value = 3.0
    session.handles["Width"].value = 1.0
    session.handles["Height"].value = 1.5
    session.handles["Whole track"].value = False
    session.handles["Set dimensions"].value = True
    assert np.allclose(app.view.box(track, frame).dims, [3.0, 1.0, 1.5])
    head = app.head_now()
    session.handles["Undo my last edit"].value = True
    assert session.notices[-1][0] == "Undone" and not session.own_edits
    assert app.head_now() == head + 1  # a new event, nothing removed
    restored = app.view.box(track, frame)
    assert np.allclose(restored.dims, old.dims) and np.allclose(restored.center, old.center)
    assert np.allclose(restored.quat, old.quat)
    rows = annotate.history(app.session, video_id=VIDEO, track_id=track, frame=frame)
    assert len(rows) == n_history + 2 and [r["event_type"] for r in rows[-2:]] == ["BoxSet"] * 2
    # A keyframe goes back to its old mode the same way.
    session.keyframe("semantic")
    assert _box(app, track, frame)["keyframe"] == "semantic"
    session.undo()
    assert _box(app, track, frame)["keyframe"] == "none"
    assert session.undo() is None and session.notices[-1][0] == "Undo refused"
    # History fills its panel.
    session.handles["History"].value = True
    content = session.markdown["History"].content
    assert "BoxSet" in content and "KeyframeSet" in content
    assert len(session.history_rows) == n_history + 4
    # A propagation is undone by one batch, one BoxSet per frame.
    frames = _frames_of(app, track)
    olds = {f: app.view.box(track, f) for f in frames}
    session.handles["Propagate dims and orientation"].value = True
    assert all(np.allclose(app.view.box(track, f).dims, olds[frame].dims) for f in frames)
    head = app.head_now()
    session.undo()
    assert app.head_now() == head + len(frames)
    for f in frames:
        assert np.allclose(app.view.box(track, f).dims, olds[f].dims)
        assert np.allclose(app.view.box(track, f).quat, olds[f].quat)


@pytest.mark.slow
def test_copy_snap_and_proportions(app, session):
    track = 2
    frames = _frames_of(app, track)
    session.select_track(track)
    session.set_frame(frames[2])
    session.handles["Copy from previous"].value = True
    copied, previous = _box(app, track, frames[2]), _box(app, track, frames[1])
    assert copied["source"] == "copied"
    assert [copied[k] for k in ("cx", "cy", "cz", "l")] == pytest.approx(
        [previous[k] for k in ("cx", "cy", "cz", "l")])
    session.set_frame(frames[3])
    session.handles["Copy from next"].value = True
    assert _box(app, track, frames[3])["source"] == "copied"
    session.handles["Snap method"].value = "percentile"
    session.handles["Snap to ground"].value = True
    assert _box(app, track, frames[3])["source"] == "snapped"
    session.handles["Species proportions"].value = True
    assert _box(app, track, frames[3])["source"] == "proportions"
    assert [e.what for e in session.own_edits] == [
        "Copy from prev", "Copy from next", "Snap to ground (percentile)",
        "Species proportions"]


@pytest.mark.slow
def test_stale_version_is_refused_and_refreshed(app, session):
    track, frame = 5, _frames_of(app, 5)[0]
    session.select_track(track)
    session.set_frame(frame)
    other = app.session_for_tests()
    try:
        seen = session.versions.get(track, 0)
        # Another writer edits the track first (no refresh reaches this client: no poller).
        annotate.set_box(app.session, VIDEO, track, frame, dims=[2.0, 1.0, 1.0],
                         track_wide=False)
        head = app.head_now()
        assert session.keyframe("full") is None
        title, body = session.notices[-1]
        assert title == "Edit refused" and f"track {track}" in body
        assert app.head_now() == head  # nothing written
        assert session.versions[track] == seen + 1  # refreshed
        assert _box(app, track, frame)["keyframe"] == "none"
        assert session.keyframe("full") is not None  # now it sees the current version
        # Every client is redrawn after an edit.
        assert other.versions[track] == seen + 2
        assert "keyframe: full" in other.selected_markdown() or other.track != track
    finally:
        other.close()


@pytest.mark.slow
def test_two_tabs_edits_carry_their_own_actors(app, session):
    other = app.session_for_tests()
    try:
        for tab, track in ((session, 1), (other, 2)):
            tab.select_track(track)
            tab.set_frame(_frames_of(app, track)[0])
            assert tab.review("accepted") is not None
        rows = _query(app, "SELECT track_id, actor FROM history WHERE event_type = "
                      "'BoxReviewed' ORDER BY global_position DESC LIMIT 2")
        actors = {r["track_id"]: r["actor"] for r in rows}
        assert actors == {1: session.actor, 2: other.actor}
        assert session.actor != other.actor
        assert session.actor == f"{default_actor()}@{session.name}"
    finally:
        other.close()


def test_note(app, session):
    session.select_track(1)
    session.set_frame(app.frames[2])
    session.handles["Note"].value = "zebra limps"
    session.handles["Add note"].value = True
    notes = _query(app, "SELECT text, track_id, frame, actor FROM notes WHERE video_id = ? "
                   "AND text = 'zebra limps'", [VIDEO])
    assert len(notes) == 1
    note = notes[0]
    assert (note["track_id"], note["frame"]) == (1, app.frames[2])
    assert note["actor"].startswith("user:") and note["actor"].endswith(session.name)
    assert session.handles["Note"].value == ""


@pytest.mark.slow
def test_poll_sees_other_processes(app, session):
    assert not app.poll_once()
    batch = AppendBatch(stream_id=video_stream(VIDEO), events=[NoteAdded(
        video_id=VIDEO, text="from elsewhere").to_new_event(actor="user:someone")])
    write_segment(app.store_path / "inbox", [batch], schema_registry())
    head = app.view.head
    assert app.poll_once()  # ingested the segment, read the views again, redrew
    assert app.view.head == head + 1
    assert _query(app, "SELECT count(*) AS n FROM notes WHERE text = 'from elsewhere'",
                  [])[0]["n"] == 1
    assert not app.poll_once()


class ShiftedApp(AnnotationApp):
    """The survey's reconstruction moved far from the world origin."""

    def load_reconstruction(self, frame):
        recon = super().load_reconstruction(frame)
        cam2world = recon.cam2world.copy()
        cam2world[:3, 3] += SHIFT
        return dataclasses.replace(recon, cam2world=cam2world)


@pytest.mark.slow
def test_cloud_is_float32_recentred(app):
    # Frame-switch time is measured by benchmarks/app_bench.py, not here.
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    shifted = ShiftedApp(app.session, VIDEO, server, max_points=100_000, poll_s=None)
    try:
        s = shifted.session_for_tests()
        for f in shifted.frames[1:] + shifted.frames[:1]:
            s.set_frame(f)
            assert s.frame == f
        frame = shifted.frames[5]
        s.set_frame(frame)
        node = s.nodes["points"]
        assert node.precision == "float32" and node.points.dtype == np.float32
        assert len(node.points) == 100_000
        recon = shifted.load_reconstruction(frame)
        first = shifted.load_reconstruction(shifted.frames[0])
        assert np.allclose(shifted.origin, first.cam2world[:3, 3])
        assert np.abs(shifted.origin).max() > 1000
        data = shifted.frame_data(frame)
        world = recon.points_world().reshape(-1, 3)[data.pixels]
        assert np.allclose(node.points.astype(float) + shifted.origin, world, atol=1e-3)
        assert np.abs(node.points).max() < 500  # re-centred: near the origin
        assert np.allclose(s.nodes["camera"].position, recon.cam2world[:3, 3] - shifted.origin)
        for track, nodes in s.box_nodes.items():
            assert np.allclose(nodes.frame.position,
                               shifted.view.box(track, frame).center - shifted.origin)
        # The selected animal is highlighted, the rest dimmed.
        colors = node.colors
        assert colors.shape == (100_000, 3) and colors.dtype == np.uint8
        if shifted.mask_rle(frame, s.track) is not None:
            assert (colors != data.colors).any()
        # Deterministic downsampling.
        again = ShiftedApp._compute_frame(shifted, frame)
        assert np.array_equal(again.pixels, data.pixels)
        s.close()
    finally:
        shifted.close()
        server.stop()


@pytest.mark.slow
def test_a_split_and_a_merge_of_tracks_that_overlap_cannot_be_undone(app, session):
    kept, gone = app.view.tracks[-2], app.view.tracks[-1]
    shared = sorted(set(app.view.by_track[kept]) & set(app.view.by_track[gone]))
    follows = min(app.view.by_track[gone]) > max(app.view.by_track[kept])
    session.select_track(kept)
    session.handles["Other track"].value = gone
    head = app.head_now()
    if shared:  # two boxes in one frame: refused until someone says whose box joins
        session.handles["Merge"].value = True
        assert session.notices[-1][0] == "Edit refused" and "both have a box" in (
            session.notices[-1][1]) and app.head_now() == head
        session.handles["Where both have a box"].value = MERGE_CHOICES[1]
    session.handles["Merge"].value = True
    assert sorted(app.view.by_track.get(gone, {})) == shared
    assert (str(gone) in session.handles["Track"].options) == bool(shared)
    head = app.head_now()
    session.undo()
    if follows:  # one frame parts them again (tests/wildlift/test_cli_annotate.py)
        assert app.head_now() == head + 1 and gone in app.view.by_track
        return
    assert session.notices[-1][0] == "Undo refused"
    assert "did not begin after" in session.notices[-1][1]
    assert app.head_now() == head
    frames = _frames_of(app, kept)
    session.set_frame(frames[len(frames) // 2])
    session.handles["Split here"].value = True
    new = max(app.view.tracks)
    assert new > gone and min(app.view.by_track[new]) == frames[len(frames) // 2]
    assert session.undo() is None and app.head_now() == head + 1


@pytest.mark.slow
def test_cli_serves_until_interrupted(built, monkeypatch):
    _, spare = built

    def interrupted() -> None:
        time.sleep(0.2)
        raise KeyboardInterrupt

    monkeypatch.setattr(app_commands, "_wait", interrupted)
    result = CliRunner().invoke(app_commands.annotate,
                                ["--store", str(spare), VIDEO, "--port", "0"])
    assert result.exit_code == 0, result.output
    assert f"{VIDEO}: annotating at http://127.0.0.1:" in result.output
    assert "stopped" in result.output
    help_text = CliRunner().invoke(app_commands.annotate, ["--help"]).output
    assert "Example:" in help_text and "wildlift annotate --store ./survey" in help_text


@pytest.mark.slow
def test_a_video_the_tool_cannot_show_is_refused_before_any_server_starts(built, monkeypatch):
    _, spare = built

    def no_server(*args, **kwargs):
        raise AssertionError("a server started")

    monkeypatch.setattr(viser, "ViserServer", no_server)
    result = CliRunner().invoke(main, ["annotate", "--store", str(spare), "nosuch"])
    assert result.exit_code == 1, result.output
    assert result.stderr.strip().splitlines() == [
        f"Error: video 'nosuch' is not in the store (it has {VIDEO}); run `wildlift ingest` "
        "first"]
