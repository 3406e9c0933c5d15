"""The annotation app end to end: a real browser (headless system Chromium) clicks the
viser GUI and drags the gizmo; the store says what happened.

One small simulated flight (zebra-herd, seed 0, 12 frames at 320x180: under 20,000
points) is fitted into a store; the test process holds it (`Session.hold`) and serves it with
`AnnotationApp` on a viser server bound to 127.0.0.1, so the tests read the store while the
app writes it. One browser for the module; the first page is shared by the tests.

Without a system ``chromium`` the tests skip, unless WILDLIFT_REQUIRE_BROWSER is set (CI).
WILDLIFT_SCREENSHOT=1 writes the README's screenshot to docs/annotate.png.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
from support import browser as ui
from support.sim import fitted_store

from store import AppendBatch
from wildlift.events import BoxReviewed, track_stream
from wildlift.session import Session

pytestmark = pytest.mark.slow

VIDEO = "herd"
FRAMES, SIZE, MAX_POINTS = 12, (320, 180), 20_000
READY = "Keyframe (full)"
REPO = Path(__file__).resolve().parents[3]
SEEN_WITHIN_S = 1.0
"""How soon another client's edit must show (the app's promise)."""
SLACK_S = 4.0
"""Headroom on top of that for software rendering on a small CI machine."""


# --- fixtures ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def browser():
    with ui.chromium() as b:
        yield b


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    from wildlift.sim import simulate

    work = tmp_path_factory.mktemp("annotate-app")
    flight = work / "flight"
    simulate(flight, "zebra-herd", 0, frames=FRAMES, size=SIZE)
    fitted_store(flight, work / "store", VIDEO)
    return work / "store"


@pytest.fixture(scope="module")
def served(browser, store):
    """``(server, held store)``: the app serving the store from this process."""
    import viser

    from wildlift.annotate.app import AnnotationApp

    with Session.hold(store) as held:
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        app = AnnotationApp(held, VIDEO, server, max_points=MAX_POINTS)
        try:
            _HELD[store] = held
            yield server, held.store
        finally:
            for name in ("close", "stop"):
                if callable(getattr(app, name, None)):
                    getattr(app, name)()
                    break
            server.stop()


@pytest.fixture(scope="module")
def server(served):
    return served[0]


@pytest.fixture(scope="module")
def held(served):
    return served[1]


@pytest.fixture(scope="module")
def client_a(browser, server):
    """``(page, client)``: the first browser page, shared by the tests."""
    page, client = ui.open_client(browser, server, ready=READY)
    yield page, client
    page.context.close()


@pytest.fixture(scope="module")
def track(store) -> tuple[int, int]:
    """``(track, f)``: the track with the most fitted boxes and its first frame ``f`` with
    fitted boxes at f, f + 1 and f + 2 (f > 0, so the frame controls move both ways)."""
    boxes = _rows(store, "SELECT track_id, frame FROM boxes WHERE video_id = ? "
                  "ORDER BY track_id, frame", [VIDEO])
    frames: dict[int, set[int]] = {}
    for b in boxes:
        frames.setdefault(b["track_id"], set()).add(b["frame"])
    for t in sorted(frames, key=lambda t: (-len(frames[t]), t)):
        for f in sorted(frames[t]):
            if f > 0 and {f + 1, f + 2} <= frames[t]:
                return t, f
    pytest.fail(f"no track with three consecutive boxes in {frames}")


# --- helpers -------------------------------------------------------------------------------


_HELD: dict[Path, Session] = {}
"""The session the app holds, by store path: this process reads through it."""


def _rows(store: Path, sql: str, params: list | None = None) -> list[dict]:
    with _HELD[store].reading() as opened:
        return opened.query(sql, params or []).to_pylist()


def _box(store: Path, track: int, frame: int) -> dict | None:
    rows = _rows(store, "SELECT * FROM boxes WHERE video_id = ? AND track_id = ? AND "
                 "frame = ?", [VIDEO, track, frame])
    return rows[0] if rows else None


def _history(store: Path, track: int, frame: int, event_type: str) -> list[dict]:
    return _rows(store, "SELECT * FROM history WHERE video_id = ? AND track_id = ? AND "
                 "frame = ? AND event_type = ? ORDER BY global_position",
                 [VIDEO, track, frame, event_type])


def _version(store: Path, track: int) -> int:
    with _HELD[store].reading() as opened:  # the held store, under its lock
        return opened.stream_version(track_stream(VIDEO, track))


def _gizmo(client) -> tuple[object, np.ndarray, np.ndarray] | None:
    """``(handle, R, t)``: the client's one visible transform gizmo and its pose in the
    scene (the app shows world - origin; rotations and displacements are the world's);
    None unless there is exactly one."""
    gizmos = {n: g for n, g in ui.transform_controls(client.scene).items() if g.visible}
    if len(gizmos) != 1:
        return None
    (name, handle), = gizmos.items()
    R, t = ui.world_pose(client.scene, name)
    return handle, R, t


def _wait_for(condition, timeout: float) -> bool:
    """Whether ``condition`` came true within ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return False


# --- the tests -----------------------------------------------------------------------------


def test_keyframe_then_interpolate_fills_the_frame_between(client_a, store, track):
    page, _ = client_a
    t, f = track
    ui.go_to(page, t, f)
    ui.click(page, "Keyframe (full)")
    ui.wait_until(lambda: (_box(store, t, f) or {}).get("keyframe") == "full",
                  message=f"frame {f} a full keyframe")
    for step in (1, 2):
        ui.click(page, "Next frame")
        ui.wait_until(lambda s=step: ui.current_frame(page) == f + s, message=f"frame {f + step}")
    ui.click(page, "Interpolate")
    ui.wait_until(lambda: (_box(store, t, f + 2) or {}).get("keyframe") == "full",
                  message=f"frame {f + 2} a full keyframe")
    start, middle, end = (_box(store, t, f + i) for i in range(3))
    assert start["keyframe"] == "full" and end["keyframe"] == "full"
    assert middle["source"] == "interpolated" and middle["keyframe"] == "none"
    # The frame controls go back too.
    ui.click(page, "Previous frame")
    ui.wait_until(lambda: ui.current_frame(page) == f + 1, message=f"back to frame {f + 1}")


def test_label_faces_then_accept(client_a, store, track):
    page, _ = client_a
    t, f = track
    frame = f + 2
    ui.go_to(page, t, frame)
    before = _rows(store, "SELECT * FROM face_labels WHERE video_id = ? AND track_id = ? AND "
                   "frame = ?", [VIDEO, t, frame])
    assert before and before[0]["front"] == "+x"  # the automatic labelling
    # Turned half round about the top: front -x, top +z, left = top x front = -y.
    for label, axis in (("Front face", "-x"), ("Top face", "+z"), ("Left face", "-y")):
        ui.choose(page, label, axis)
        ui.wait_until(lambda label=label, axis=axis: ui.dropdown_value(page, label) == axis,
                      message=f"{label} = {axis}")
    ui.click(page, "Label faces")

    def labelled():
        rows = _rows(store, "SELECT * FROM face_labels WHERE video_id = ? AND track_id = ? "
                     "AND frame = ?", [VIDEO, t, frame])
        return rows and rows[0]["front"] == "-x" and rows[0]

    row = ui.wait_until(labelled, message="the face labels written")
    assert {k: row[k] for k in ("front", "back", "left", "right", "top", "bottom")} == {
        "front": "-x", "back": "+x", "left": "-y", "right": "+y", "top": "+z", "bottom": "-z"}
    assert row["source"] != "auto"
    assert len(_history(store, t, frame, "FacesLabelled")) == 1

    ui.click(page, "Accept")
    ui.wait_until(lambda: _box(store, t, frame)["reviewed"] == "accepted",
                  message="the box accepted")
    assert len(_history(store, t, frame, "BoxReviewed")) == 1


def test_dragging_the_gizmo_sets_the_box_once(client_a, store, track):
    page, client = client_a
    t, f = track
    frame = f + 2
    ui.go_to(page, t, frame)
    before = _box(store, t, frame)
    n_before = len(_history(store, t, frame, "BoxSet"))
    handle, R, origin = ui.wait_until(lambda: _gizmo(client),
                                      message="one gizmo, on the selected box")
    phases: list[str] = []

    @handle.on_update
    async def _seen(event) -> None:  # a probe beside the app's own callback
        phases.append(event.phase)

    # Look at the gizmo obliquely from above the box (its local +z is up).
    box_R = ui._rotation([before["qw"], before["qx"], before["qy"], before["qz"]])
    scale = float(handle.scale)
    reach = 4.0 * max(scale, before["l"], before["w"])
    ui.look_at(client, origin, reach * (0.45 * box_R[:, 0] - 0.6 * box_R[:, 1]
                                        + 0.75 * box_R[:, 2]))
    centre = ui.project(page, client, origin)
    used = None
    for axis in (0, 1):  # the gizmo's x arrow; its y arrow if the press missed the first
        tip = ui.project(page, client, origin + 0.85 * scale * R[:, axis])
        assert ui.on_canvas(page, centre) and ui.on_canvas(page, tip), (centre, tip)
        along = np.subtract(tip, centre)
        along = 90.0 * along / np.linalg.norm(along)
        ui.drag(page, tip, (tip[0] + along[0], tip[1] + along[1]), steps=10)
        used = axis
        if _wait_for(lambda: "end" in phases, 8.0) or phases:
            break
    assert phases and phases[0] == "start" and phases[-1] == "end", phases

    ui.wait_until(lambda: len(_history(store, t, frame, "BoxSet")) > n_before,
                  message="the drag's BoxSet")
    time.sleep(1.5)  # and no second one follows
    sets = _history(store, t, frame, "BoxSet")
    assert len(sets) == n_before + 1, [s["after"] for s in sets]
    after = _box(store, t, frame)
    moved = np.subtract([after["cx"], after["cy"], after["cz"]],
                        [before["cx"], before["cy"], before["cz"]])
    assert np.linalg.norm(moved) > 0.01, moved
    # An arrow moves the box along that one axis of the gizmo, keeping its size.
    assert abs(float(moved @ R[:, used])) > 0.95 * np.linalg.norm(moved), (moved, R[:, used])
    assert [after["l"], after["w"], after["h"]] == pytest.approx(
        [before["l"], before["w"], before["h"]])
    assert after["source"] == "edited"


def test_a_stale_edit_is_refused_and_every_client_sees_the_others(
        browser, server, held, client_a, store, track, monkeypatch):
    page_a, _ = client_a
    t, f = track
    frame = f + 1
    page_b, _ = ui.open_client(browser, server, ready=READY)
    try:
        ui.go_to(page_a, t, frame)
        ui.go_to(page_b, t, frame)
        version = _version(store, t)
        ui.wait_until(lambda: ui.shows_version(page_b, version),
                      message=f"B's Selected showing version {version}: "
                              f"{ui.selected_text(page_b)!r}")

        # A edits; B sees it within a second (plus slack for software rendering).
        ui.click(page_a, "Accept")
        ui.wait_until(lambda: _version(store, t) > version, message="A's edit written")
        written = time.monotonic()
        version = _version(store, t)
        ui.wait_until(lambda: ui.shows_version(page_b, version), SEEN_WITHIN_S + SLACK_S,
                      message=f"B showing A's edit (version {version}): "
                              f"{ui.selected_text(page_b)!r}")
        seen_after = time.monotonic() - written
        assert _box(store, t, frame)["reviewed"] == "accepted"

        # B edits from what it saw, but a third client's edit lands first (injected into
        # the very append B's click makes): B is refused, nothing of B's is written.
        stream = track_stream(VIDEO, t)
        original = held.append_batches
        third = BoxReviewed(video_id=VIDEO, track_id=t, frame=frame, verdict="accepted")
        injected: list[int] = []

        def racing(batches):
            if not injected and any(b.stream_id == stream for b in batches):
                done = original([AppendBatch(stream_id=stream, events=[
                    third.to_new_event(actor="user:third-client")])])
                injected.append(done[0].stream_version)
            return original(batches)

        monkeypatch.setattr(held, "append_batches", racing)
        ui.click(page_b, "Reject")
        ui.notification(page_b, "Edit refused").first.wait_for(state="visible",
                                                                timeout=10_000)
        monkeypatch.undo()
        assert injected, "B's click made no append"
        assert _version(store, t) == injected[0]
        assert _box(store, t, frame)["reviewed"] == "accepted"
        verdicts = [json.loads(h["after"] or "{}").get("verdict")
                    for h in _history(store, t, frame, "BoxReviewed")]
        assert "rejected" not in verdicts, verdicts
        # The refused view refreshes to the third client's version.
        ui.wait_until(lambda: ui.shows_version(page_b, injected[0]), SEEN_WITHIN_S + SLACK_S,
                      message=f"B refreshed to version {injected[0]}: "
                              f"{ui.selected_text(page_b)!r}")
        ui.wait_until(lambda: ui.shows_version(page_a, injected[0]), SEEN_WITHIN_S + SLACK_S,
                      message=f"A showing the third client's version {injected[0]}")
        assert ui.notification(page_a, "Edit refused").count() == 0
        print(f"B saw A's edit {seen_after:.2f} s after it was written")
    finally:
        page_b.context.close()


def test_screenshot(client_a, store, track, tmp_path):
    """The tool with a selected box: docs/annotate.png with WILDLIFT_SCREENSHOT=1."""
    page, client = client_a
    t, f = track
    ui.go_to(page, t, f + 2)
    _, R, origin = ui.wait_until(lambda: _gizmo(client),
                                 message="one gizmo, on the selected box")
    # From above the herd, beside the selected box, at a quarter of the drone's distance.
    reach = 60.0
    if "/camera" in ui.nodes(client.scene):  # the frame's camera frustum
        reach = float(np.linalg.norm(ui.world_pose(client.scene, "/camera")[1] - origin))
    up = np.asarray(client.camera.up_direction, dtype=float)
    ui.look_at(client, origin, 0.25 * reach * (0.5 * R[:, 0] - 0.7 * R[:, 1]) + 0.3 * reach * up)
    if os.environ.get("WILDLIFT_SCREENSHOT") == "1":
        out = REPO / "docs" / "annotate.png"
        out.parent.mkdir(exist_ok=True)
    else:
        out = tmp_path / "annotate.png"
    # The toasts ("software WebGL", the refusals above) are not part of the picture.
    page.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")
    time.sleep(0.5)
    page.screenshot(path=str(out))
    assert out.stat().st_size > 50_000
