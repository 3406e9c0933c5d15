"""One client (browser tab): its frame, selection, versions seen and own edits, with its GUI
and scene."""


from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from wildlift.annotate import service as edits
from wildlift.annotate.app.panel import (
    EDITED_SOURCES,
    HELP,
    HOTKEYS,
    LEGEND,
    MERGE_CHOICES,
    SNAP_METHODS,
    short,
)
from wildlift.annotate.app.scene import (
    ACCEPTED_RGB,
    AUTO_RGB,
    EDITED_RGB,
    FILL_RGB,
    FRONT_LIGHT_RGB,
    FRONT_RGB,
    INTERPOLATED_RGB,
    REJECTED_RGB,
    THICKNESS,
    TOP_LIGHT_RGB,
    TOP_RGB,
    box_edges,
    palette,
)
from wildlift.annotate.app.state import BoxNodes, BoxRow, OwnEdit, ViewState
from wildlift.annotate.faces import AXES
from wildlift.annotate.service import EditResult
from wildlift.errors import ConcurrencyError, InputError, StoreError, WildliftError
from wildlift.geometry import matrix_to_quat, quat_normalize
from wildlift.session import Session, client_actor

if TYPE_CHECKING:
    from wildlift.annotate.app.server import AnnotationApp

_log = logging.getLogger(__name__)


class ClientSession:
    """One client's frame, selection, versions seen and own edits, with its GUI and
    scene. Every GUI callback calls one of the public methods, which tests call too."""

    def __init__(self, app: AnnotationApp, client: Any, *, root: str = "") -> None:
        self.app = app
        self.client = client
        self.client_id: int | None = getattr(client, "client_id", None)
        self.name = (f"tab-{app.run_id}-{self.client_id}" if self.client_id is not None
                     else f"test-{root.strip('/') or 'server'}")
        """How the history names this client: ``tab-<server run>-<viser client id>``."""
        self.gui = client.gui
        self.scene = client.scene
        self.root = root
        self.frame = app.frames[0]
        at_frame = app.view.by_frame.get(self.frame, ())
        self.track: int | None = (at_frame[0].track_id if at_frame
                                  else (app.view.tracks or (None,))[0])
        self.versions: dict[int, int] = dict(app.view.versions)
        self.own_edits: list[OwnEdit] = []
        self.notices: list[tuple[str, str]] = []
        self.handles: dict[str, Any] = {}
        """GUI inputs and buttons by their exact label."""
        self.markdown: dict[str, Any] = {}
        """Markdown panels: Selected, History, Legend, Help."""
        self.commands: list[Any] = []
        self.nodes: dict[str, Any] = {}
        """Scene handles: points, camera, gizmo, trajectories, trajectory (selected)."""
        self.box_nodes: dict[int, BoxNodes] = {}
        """The frame's boxes by track."""
        self.history_rows: list[dict[str, Any]] = []
        self.last_switch_s: float | None = None
        self.playing = False
        self.closed = False
        self._play_thread: threading.Thread | None = None
        self._local = threading.local()
        self._points_key: tuple[Any, ...] | None = None
        self._drawn_box: tuple[int, int] | None = None
        self._box_keys: dict[int, tuple[Any, ...]] = {}
        """What each drawn box shows (`_row_key`), to draw only what changed."""
        self._trajectories_key: tuple[Any, ...] | None = None
        self._folders: list[Any] = []
        self.gizmo_callback: Callable[[Any], Any] | None = None
        """The transform controls' async ``on_update`` callback (tests await it)."""
        with app.lock:
            self.scene.set_up_direction(tuple(float(v) for v in app.up))
            self._build_gui()
            self._build_commands()
            self.refresh(points=True)

    # -- plumbing --------------------------------------------------------------------------

    @property
    def view(self) -> ViewState:
        return self.app.view

    @property
    def actor(self) -> str:
        """Who this client's edits and notes are by: the user and the browser tab
        (`wildlift.session.client_actor`)."""
        return client_actor(self.name)

    def notify(self, title: str, body: str) -> None:
        self.notices.append((title, body))
        add = getattr(self.client, "add_notification", None)
        if add is not None:
            try:
                add(title=title, body=body, auto_close_seconds=8.0)
            except Exception:  # a client that went away
                _log.debug("notification to client %s failed", self.client_id)

    def _quiet(self) -> bool:
        return getattr(self._local, "quiet", False)

    def _set(self, handle: Any, attribute: str, value: Any) -> None:
        """Set a handle's attribute without running our own callbacks."""
        self._local.quiet = True
        try:
            if getattr(handle, attribute) != value:
                setattr(handle, attribute, value)
        finally:
            self._local.quiet = False

    def _wire(self, handle: Any, action: Callable[[Any], None], *, click: bool = False) -> None:
        def callback(event: Any) -> None:
            if self._quiet() or self.closed:
                return
            try:
                action(event)
            except Exception as error:  # shown, never lost in the thread pool
                _log.exception("GUI action failed")
                self.notify("Error", f"{type(error).__name__}: {error}")

        (handle.on_click if click else handle.on_update)(callback)

    # -- GUI ---------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui, h, app = self.gui, self.handles, self.app
        tracks = [str(t) for t in self.view.tracks]
        with self._folder("Frame"):
            h["Frame"] = gui.add_slider("Frame", min=app.frames[0], max=app.frames[-1],
                                        step=1, initial_value=self.frame)
            h["Play"] = gui.add_checkbox("Play", False)
            h["Previous frame"] = gui.add_button("Previous frame")
            h["Next frame"] = gui.add_button("Next frame")
            h["Next box to check"] = gui.add_button("Next box to check")
        with self._folder("Track"):
            h["Track"] = gui.add_dropdown("Track", tracks,
                                          initial_value=str(self.track) if self.track
                                          is not None else tracks[0])
            self.markdown["Selected"] = gui.add_markdown("**Selected**")
        with self._folder("Box"):
            h["Length"] = gui.add_number("Length", 1.0, min=1e-6, step=0.01)
            h["Width"] = gui.add_number("Width", 1.0, min=1e-6, step=0.01)
            h["Height"] = gui.add_number("Height", 1.0, min=1e-6, step=0.01)
            h["Whole track"] = gui.add_checkbox(
                "Whole track", True, hint="New dimensions for every box of the track "
                "(one animal, one size); off: this frame's box alone")
            h["Set dimensions"] = gui.add_button("Set dimensions")
            h["Front face"] = gui.add_dropdown("Front face", AXES, initial_value="+x")
            h["Top face"] = gui.add_dropdown("Top face", AXES, initial_value="+z")
            h["Left face"] = gui.add_dropdown("Left face", AXES, initial_value="+y")
            h["Label faces"] = gui.add_button("Label faces")
            for label in ("Keyframe (full)", "Keyframe (semantic)", "Unset keyframe",
                          "Interpolate", "Copy from previous", "Copy from next"):
                h[label] = gui.add_button(label)
            h["Snap method"] = gui.add_dropdown("Snap method", SNAP_METHODS,
                                                initial_value="ransac")
            for label in ("Snap to ground", "Species proportions",
                          "Propagate dims and orientation", "Accept", "Reject"):
                h[label] = gui.add_button(label)
        with self._folder("Tracks"):
            h["Other track"] = gui.add_number("Other track", 0, min=0, step=1)
            h["Where both have a box"] = gui.add_dropdown(
                "Where both have a box", MERGE_CHOICES, initial_value=MERGE_CHOICES[0])
            h["Merge"] = gui.add_button("Merge")
            h["Split here"] = gui.add_button("Split here")
        h["Undo my last edit"] = gui.add_button("Undo my last edit")
        h["History"] = gui.add_button("History")
        self.markdown["History"] = gui.add_markdown("**History**\n\n(press *History*)")
        h["Note"] = gui.add_text("Note", "")
        h["Add note"] = gui.add_button("Add note")
        self.markdown["Legend"] = gui.add_markdown(LEGEND)
        self.markdown["Help"] = gui.add_markdown(HELP)

        self._wire(h["Frame"], lambda e: self.set_frame(int(round(e.target.value))))
        self._wire(h["Play"], lambda e: self.set_playing(bool(e.target.value)))
        self._wire(h["Previous frame"], lambda e: self.previous_frame(), click=True)
        self._wire(h["Next frame"], lambda e: self.next_frame(), click=True)
        self._wire(h["Next box to check"], lambda e: self.next_to_check(), click=True)
        self._wire(h["Track"], lambda e: self.select_track(int(e.target.value)))
        buttons: dict[str, Callable[[], Any]] = {
            "Set dimensions": self.set_dimensions,
            "Label faces": self.label_faces,
            "Keyframe (full)": lambda: self.keyframe("full"),
            "Keyframe (semantic)": lambda: self.keyframe("semantic"),
            "Unset keyframe": lambda: self.keyframe("none"),
            "Interpolate": self.interpolate,
            "Copy from previous": lambda: self.copy_from("prev"),
            "Copy from next": lambda: self.copy_from("next"),
            "Snap to ground": self.snap,
            "Species proportions": self.proportions,
            "Propagate dims and orientation": self.propagate,
            "Accept": self.accept,
            "Reject": self.reject,
            "Merge": self.merge,
            "Split here": self.split,
            "Undo my last edit": self.undo,
            "History": self.show_history,
            "Add note": self.add_note,
        }
        for label, action in buttons.items():
            self._wire(h[label], lambda e, action=action: action(), click=True)

    def _folder(self, label: str) -> Any:
        folder = self.gui.add_folder(label)
        self._folders.append(folder)
        return folder

    def _build_commands(self) -> None:
        """Hotkeys through viser's command palette (browser clients only)."""
        if not isinstance(self.client, viser.ClientHandle):
            return
        for label, key, method, control in HOTKEYS:
            command = self.gui.add_command(label, hotkey=key,  # type: ignore[arg-type]
                                           description=f"as the {control!r} control")
            action = getattr(self, method)
            command.on_trigger(lambda e, action=action: self._guarded(action))
            self.commands.append(command)

    def _guarded(self, action: Callable[[], Any]) -> None:
        try:
            action()
        except Exception as error:
            _log.exception("command failed")
            self.notify("Error", f"{type(error).__name__}: {error}")

    def _sync_gui(self) -> None:
        h, view = self.handles, self.view
        self._set(h["Frame"], "value", self.frame)
        options = tuple(str(t) for t in view.tracks) or ("none",)
        if tuple(h["Track"].options) != options:
            self._set(h["Track"], "options", options)
        if self.track is not None and str(self.track) in options:
            self._set(h["Track"], "value", str(self.track))
        box = view.box(self.track, self.frame)
        if box is not None:
            for label, value in zip(("Length", "Width", "Height"), box.dims, strict=True):
                self._set(h[label], "value", round(float(value), 4))
            self._set(h["Front face"], "value", box.front)
            self._set(h["Top face"], "value", box.top)
            self._set(h["Left face"], "value", box.left)
        self._set(self.markdown["Selected"], "content", self.selected_markdown())

    def selected_markdown(self) -> str:
        box = self.view.box(self.track, self.frame)
        version = self.versions.get(self.track, 0) if self.track is not None else 0
        species = self.view.classes.get(self.track) if self.track is not None else None
        lines = ["**Selected**", "",
                 f"- track: {self.track if self.track is not None else '—'}"
                 + (f" ({species})" if species else ""),
                 f"- frame: {self.frame}"]
        if box is None:
            lines.append("- no box at this frame")
        else:
            lines += [f"- source: {box.source}", f"- keyframe: {box.keyframe}",
                      f"- reviewed: {box.reviewed or 'no'}",
                      f"- faces: front {box.front}, top {box.top}, left {box.left}",
                      "- dims: " + ", ".join(f"{v:.3f}" for v in box.dims)]
            if box.confidence is not None:
                lines.append(f"- fit confidence: {box.confidence:.2f}")
        lines.append(f"- version: {version}")
        return "\n".join(lines)

    # -- scene -------------------------------------------------------------------------------

    def refresh(self, *, points: bool = False) -> None:
        """Redraw from the app's current view: versions seen, GUI values, boxes, gizmo,
        trajectories, and the cloud when the frame or the highlighted mask changed."""
        with self.app.lock:
            if self.closed:
                return
            self.versions = dict(self.view.versions)
            if self.track is not None and self.track not in self.view.by_track:
                at_frame = self.view.by_frame.get(self.frame, ())
                self.track = at_frame[0].track_id if at_frame else (
                    self.view.tracks or (None,))[0]
            self._sync_gui()
            self._draw_points(force=points)
            self._draw_boxes()
            self._draw_gizmo()
            self._draw_trajectories()

    def _draw_points(self, *, force: bool = False) -> None:
        data = self.app.frame_data(self.frame)
        key = (self.frame, self.track, self.app.mask_rle(self.frame, self.track))
        if not force and key == self._points_key and "points" in self.nodes:
            return
        self._points_key = key
        self.nodes["points"] = self.scene.add_point_cloud(
            f"{self.root}/points", data.points, self.app.highlighted_colors(data, self.track),
            point_size=data.point_size, point_shape="rounded", precision="float32")
        c2w = data.cam2world
        self.nodes["camera"] = self.scene.add_camera_frustum(
            f"{self.root}/camera", fov=data.fov, aspect=data.aspect,
            scale=0.08 * data.depth_scale, thickness=0.002 * data.depth_scale,
            image=data.image, format="jpeg", color=(255, 255, 255),
            wxyz=matrix_to_quat(c2w[:3, :3]), position=c2w[:3, 3] - self.app.origin)

    def _draw_boxes(self) -> None:
        # Only the boxes whose row changed are drawn again: a refresh after one edit sends
        # every tab one box, not all of the frame's.
        rows = {box.track_id: box for box in self.view.by_frame.get(self.frame, ())}
        for track in list(self.box_nodes):
            if track not in rows or _row_key(rows[track]) != self._box_keys.get(track):
                self.box_nodes.pop(track).frame.remove()
                self._box_keys.pop(track, None)
        for track, box in rows.items():
            if track not in self.box_nodes:
                self.box_nodes[track] = self._draw_box(box)
                self._box_keys[track] = _row_key(box)

    def _draw_box(self, box: BoxRow) -> BoxNodes:
        name = f"{self.root}/boxes/t{box.track_id}"
        interpolated = box.source == "interpolated"
        frame_node = self.scene.add_frame(name, show_axes=False,
                                          position=box.center - self.app.origin,
                                          wxyz=quat_normalize(box.quat))
        segments, roles = box_edges(box.dims, box.front, box.top, interpolated)
        other = (INTERPOLATED_RGB if interpolated else
                 EDITED_RGB if box.source in EDITED_SOURCES else AUTO_RGB)
        front, top = ((FRONT_LIGHT_RGB, TOP_LIGHT_RGB) if interpolated else (FRONT_RGB, TOP_RGB))
        table = np.array([front, top, other], dtype=np.uint8)
        colors = np.repeat(table[roles][:, None, :], 2, axis=1)
        edges = self.scene.add_line_segments(f"{name}/edges", segments, colors,
                                     thickness=THICKNESS.get(box.keyframe, 2.0),
                                     thickness_units="screen")
        fill = (ACCEPTED_RGB if box.reviewed == "accepted" else
                REJECTED_RGB if box.reviewed == "rejected" else FILL_RGB)
        pick = self.scene.add_box(f"{name}/fill", color=fill,
                                  dimensions=tuple(float(v) for v in box.dims),
                                  opacity=0.2 if box.keyframe != "none" else 0.07,
                                  cast_shadow=False, receive_shadow=False)
        track = box.track_id
        pick.on_click(lambda _e, track=track: self._guarded(lambda: self.select_track(track)))
        text = f"track {box.track_id} · {box.source}"
        label = self.scene.add_label(f"{name}/label", text,
                                     position=(0.0, 0.0, float(box.dims[2]) / 2),
                                     anchor="bottom-center")
        return BoxNodes(frame_node, edges, pick, label, text)

    def _draw_gizmo(self) -> None:
        box = self.view.box(self.track, self.frame)
        gizmo = self.nodes.get("gizmo")
        if box is None:
            if gizmo is not None:
                gizmo.visible = False
            self._drawn_box = None
            return
        position = box.center - self.app.origin
        wxyz = quat_normalize(box.quat)
        scale = float(max(box.dims)) * 1.2
        if gizmo is None:
            gizmo = self.scene.add_transform_controls(
                f"{self.root}/gizmo", scale=scale, position=position, wxyz=wxyz)

            async def on_update(event: viser.TransformControlsEvent) -> None:
                await self.on_gizmo(event.phase, np.array(event.target.position),
                                    np.array(event.target.wxyz))

            gizmo.on_update(on_update)
            self.nodes["gizmo"] = gizmo
            self.gizmo_callback = on_update
        else:
            gizmo.position = position
            gizmo.wxyz = wxyz
            if abs(gizmo.scale - scale) > 1e-9 * scale:
                gizmo.scale = scale
            gizmo.visible = True
        self._drawn_box = (box.track_id, box.frame)

    def _draw_trajectories(self) -> None:
        others, other_colors, mine = [], [], []
        for track, by_frame in self.view.by_track.items():
            if len(by_frame) < 2:
                continue
            centres = np.array([by_frame[f].center for f in sorted(by_frame)]) - self.app.origin
            segments = np.stack([centres[:-1], centres[1:]], axis=1)
            if track == self.track:
                mine.append(segments)
            else:
                others.append(segments)
                other_colors.append(np.broadcast_to(
                    np.array(palette(track), dtype=np.uint8), segments.shape).copy())
        drawn = (self.track, *(np.concatenate(a).tobytes() if a else b""
                               for a in (others, other_colors, mine)))
        if drawn == self._trajectories_key:
            return  # the same lines: nothing to send
        self._trajectories_key = drawn
        if others:
            self.nodes["trajectories"] = self.scene.add_line_segments(
                f"{self.root}/trajectories", np.concatenate(others).astype(np.float32),
                np.concatenate(other_colors), thickness=1.5, thickness_units="screen")
        elif "trajectories" in self.nodes:
            self.nodes.pop("trajectories").remove()
        if mine:
            self.nodes["trajectory"] = self.scene.add_line_segments(
                f"{self.root}/trajectory", np.concatenate(mine).astype(np.float32),
                (255, 255, 255), thickness=3.0, thickness_units="screen")
        elif "trajectory" in self.nodes:
            self.nodes.pop("trajectory").remove()

    # -- navigation ------------------------------------------------------------------------

    def set_frame(self, frame: int) -> None:
        """Show a sampled frame (the nearest one to ``frame``)."""
        frames = self.app.frames
        frame = min(frames, key=lambda f: abs(f - frame))
        start = time.perf_counter()
        with self.app.lock:
            self.frame = frame
            self.history_rows = []
            self._set(self.markdown["History"], "content", "**History**\n\n(press *History*)")
            self.refresh()
        self.last_switch_s = time.perf_counter() - start

    def next_frame(self, *, wrap: bool = False) -> None:
        frames = self.app.frames
        i = frames.index(self.frame)
        if i + 1 < len(frames):
            self.set_frame(frames[i + 1])
        elif wrap:
            self.set_frame(frames[0])

    def previous_frame(self) -> None:
        frames = self.app.frames
        i = frames.index(self.frame)
        if i > 0:
            self.set_frame(frames[i - 1])

    def next_to_check(self) -> tuple[int, int] | None:
        """Select the automatic, unreviewed box with the lowest fit confidence (ties: track,
        then frame) and show its frame; (track, frame), or None (with a notice) when no
        box is left to check."""
        with self.app.lock:
            waiting = [r for r in self.view.rows if r.source == "auto" and r.reviewed is None
                       and r.confidence is not None]
            if not waiting:
                self.notify("Nothing to check", "every automatic box with a confidence has "
                            "been reviewed")
                return None
            box = min(waiting, key=lambda r: (r.confidence, r.track_id, r.frame))
            self.track = box.track_id
        self.set_frame(box.frame)
        return box.track_id, box.frame

    def set_playing(self, playing: bool) -> None:
        """Step through the frames (looping) until stopped."""
        self.playing = bool(playing)
        self._set(self.handles["Play"], "value", self.playing)
        thread = self._play_thread
        if self.playing and (thread is None or not thread.is_alive()):
            self._play_thread = threading.Thread(target=self._play, name="annotate-play",
                                                 daemon=True)
            self._play_thread.start()
        elif not self.playing and thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5.0)  # the step in progress finishes first

    def toggle_play(self) -> None:
        self.set_playing(not self.playing)

    def _play(self) -> None:
        while self.playing and not self.closed:
            start = time.perf_counter()
            try:
                self.next_frame(wrap=True)
            except Exception:
                _log.exception("playback failed")
                self.playing = False
                break
            time.sleep(max(0.0, self.app.play_period_s - (time.perf_counter() - start)))

    def select_track(self, track: int) -> None:
        with self.app.lock:
            if track not in self.view.by_track:
                self.notify("No such track", f"video {self.app.video_id!r} has no track "
                            f"{track}")
                self._sync_gui()
                return
            self.track = int(track)
            self.history_rows = []
            self._set(self.markdown["History"], "content", "**History**\n\n(press *History*)")
            self.refresh()

    # -- edits -------------------------------------------------------------------------------

    def _edit(self, what: str, call: Callable[[int, int], EditResult], *,
              track: int | None = None) -> EditResult | None:
        """Run one service command on the selected track with the version this client
        saw; a stale version is refused (notice + refresh), as is a bad edit."""
        with self.app.lock:
            track = self.track if track is None else track
            if track is None:
                self.notify("Edit refused", f"{what}: select a track first")
                return None
            expected = self.versions.get(track, 0)
            try:
                result = call(track, expected)
            except ConcurrencyError as error:
                self.notify("Edit refused", f"{what}: someone else changed track {track} "
                            f"first ({error}); the view is refreshed, look and try again")
                self.app.changed()
                return None
            except (WildliftError, StoreError) as error:
                self.notify("Edit refused", f"{what}: {error}")
                return None
            self.own_edits.append(OwnEdit(what, track, self.frame, result.stream_id,
                                          expected, result.version))
            self.app.changed()
            return result

    def _service(self) -> tuple[Session, str]:
        return self.app.session, self.app.video_id

    async def on_gizmo(self, phase: str, position: np.ndarray, wxyz: np.ndarray
                       ) -> EditResult | None:
        """The gizmo's callback body. Awaited by an async callback, so the phases of a drag
        stay in order; the work runs off the event loop. "start" and "update" only move
        the box on screen; "end" writes one `BoxSet`."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(None, self.gizmo_event, phase, position, wxyz)

    def gizmo_event(self, phase: str, position: Sequence[float], wxyz: Sequence[float]
                    ) -> EditResult | None:
        """One phase of a drag, gizmo coordinates (re-centred)."""
        if phase != "end":
            nodes = self.box_nodes.get(self.track) if self.track is not None else None
            if nodes is not None:
                nodes.frame.position = np.asarray(position, dtype=float)
                nodes.frame.wxyz = np.asarray(wxyz, dtype=float)
                self._box_keys.pop(self.track, None)  # moved on screen: redraw it next
            return None
        return self.drag_end(position, wxyz)

    def drag_end(self, position: Sequence[float], wxyz: Sequence[float]) -> EditResult | None:
        """Set the selected box's centre (gizmo position + origin) and rotation."""
        center = [float(v) for v in np.asarray(position, dtype=float) + self.app.origin]
        quat = [float(v) for v in quat_normalize(np.asarray(wxyz, dtype=float))]
        store, video = self._service()
        frame = self.frame
        return self._edit("Move box", lambda t, v: edits.set_box(
            store, video, t, frame, center=center, quat=quat, expected_version=v,
            actor=self.actor))

    def set_dimensions(self, length: float | None = None, width: float | None = None,
                       height: float | None = None) -> EditResult | None:
        h = self.handles
        dims = [float(h["Length"].value if length is None else length),
                float(h["Width"].value if width is None else width),
                float(h["Height"].value if height is None else height)]
        store, video = self._service()
        frame = self.frame
        whole = bool(h["Whole track"].value)
        return self._edit("Set dimensions", lambda t, v: edits.set_box(
            store, video, t, frame, dims=dims, expected_version=v, track_wide=whole,
            actor=self.actor))

    def label_faces(self, front: str | None = None, top: str | None = None,
                    left: str | None = None) -> EditResult | None:
        h = self.handles
        front = front or h["Front face"].value
        top = top or h["Top face"].value
        left = left or h["Left face"].value
        store, video = self._service()
        frame = self.frame
        return self._edit("Label faces", lambda t, v: edits.label_faces(
            store, video, t, frame, front=front, top=top, left=left, expected_version=v,
            actor=self.actor))

    def keyframe(self, mode: str) -> EditResult | None:
        """``full``, ``semantic`` or ``none`` (unset)."""
        store, video = self._service()
        frame = self.frame
        return self._edit(f"Keyframe ({mode})", lambda t, v: edits.keyframe(
            store, video, t, frame, mode, expected_version=v,
            actor=self.actor))

    def keyframe_full(self) -> EditResult | None:
        return self.keyframe("full")

    def interpolate(self) -> list[int] | None:
        """Make this frame a full keyframe so the frames back to the track's previous
        full keyframe interpolate; returns (and notifies) the frames that do."""
        with self.app.lock:
            track = self.track
            rows = self.view.by_track.get(track, {}) if track is not None else {}
            earlier = [f for f, r in rows.items() if f < self.frame and r.keyframe == "full"]
            if not earlier:
                self.notify("Interpolate refused", f"track {track} has no full keyframe "
                            f"before frame {self.frame}: make one with Keyframe (full)")
                return None
            previous = max(earlier)
            here = rows.get(self.frame)
            if here is None or here.keyframe != "full":
                if self.keyframe("full") is None:
                    return None
                rows = self.view.by_track.get(track, {})
            frames = sorted(f for f, r in rows.items()
                            if previous < f < self.frame and r.source == "interpolated")
            if frames:
                self.notify("Interpolated", f"track {track}: frames "
                            f"{', '.join(map(str, frames))} interpolate between the full "
                            f"keyframes {previous} and {self.frame}")
            else:
                self.notify("Interpolated", f"track {track}: no frame between the full "
                            f"keyframes {previous} and {self.frame} interpolates (each has "
                            "an explicit edit, or they are adjacent)")
            return frames

    def copy_from(self, direction: str) -> EditResult | None:
        """``prev`` or ``next``: the neighbouring frame's box onto this frame."""
        store, video = self._service()
        frame = self.frame
        return self._edit(f"Copy from {direction}", lambda t, v: edits.copy_box(
            store, video, t, frame, direction, expected_version=v,
            actor=self.actor))

    def snap(self, method: str | None = None) -> EditResult | None:
        method = method or self.handles["Snap method"].value
        store, video = self._service()
        frame = self.frame
        return self._edit(f"Snap to ground ({method})", lambda t, v: edits.snap_ground(
            store, video, t, frame, method, expected_version=v,
            actor=self.actor))

    def proportions(self) -> EditResult | None:
        store, video = self._service()
        frame = self.frame
        return self._edit("Species proportions", lambda t, v: edits.proportions(
            store, video, t, frame, expected_version=v,
            actor=self.actor))

    def propagate(self) -> EditResult | None:
        store, video = self._service()
        frame = self.frame
        return self._edit("Propagate dims and orientation", lambda t, v: edits.propagate(
            store, video, t, frame, expected_version=v,
            actor=self.actor))

    def review(self, verdict: str) -> EditResult | None:
        store, video = self._service()
        frame = self.frame
        return self._edit(verdict.capitalize(), lambda t, v: edits.review(
            store, video, t, frame, verdict, expected_version=v,
            actor=self.actor))

    def accept(self) -> EditResult | None:
        return self.review("accepted")

    def reject(self) -> EditResult | None:
        return self.review("rejected")

    def merge(self, other: int | None = None, overlap: str | None = None
              ) -> EditResult | None:
        """Join ``other`` (default: the *Other track* number) into the selected track;
        ``overlap`` (default: *Where both have a box*) is one of `MERGE_CHOICES`."""
        other = int(self.handles["Other track"].value if other is None else other)
        overlap = self.handles["Where both have a box"].value if overlap is None else overlap
        store, video = self._service()
        return self._edit(f"Merge track {other}", lambda t, v: edits.merge(
            store, video, t, other, expected_version=v,
            prefer={MERGE_CHOICES[1]: t, MERGE_CHOICES[2]: other}.get(overlap)))

    def split(self) -> EditResult | None:
        store, video = self._service()
        frame = self.frame
        result = self._edit("Split here", lambda t, v: edits.split(
            store, video, t, frame, expected_version=v,
            actor=self.actor))
        if result is not None:
            self.notify("Split", f"from frame {frame} on, the animal is track "
                        f"{result.new_track_id}")
        return result

    def undo(self) -> EditResult | None:
        """Append the compensating event(s) of this session's last edit
        (`wildlift.annotate.service.plan_undo`); refused (with a notice) where none exists,
        or when the track has changed since (the edit is not the track's last any more)."""
        with self.app.lock:
            if not self.own_edits:
                self.notify("Undo refused", "nothing of yours to undo in this session")
                return None
            own = self.own_edits[-1]
            session, video = self._service()
            try:
                events = edits.plan_undo(session, video, own.track_id, own.version_before,
                                         own.version_after)
            except InputError as reason:
                self.notify("Undo refused", f"{own.what} (track {own.track_id}): {reason}")
                return None
            try:
                result = edits.apply_undo(session, video, own.track_id, events,
                                          expected_version=own.version_after,
                                          actor=self.actor)
            except ConcurrencyError:
                self.notify("Undo refused", f"{own.what}: track {own.track_id} changed since "
                            "your edit; undo only the track's last edit (the view is "
                            "refreshed)")
                self.app.changed()
                return None
            except (WildliftError, StoreError) as error:
                self.notify("Undo refused", f"{own.what}: {error}")
                return None
            self.own_edits.pop()
            self.notify("Undone", f"{own.what} on track {own.track_id} at frame {own.frame} "
                        "(a compensating event; the history keeps both)")
            self.app.changed()
            return result

    # -- reading and notes -------------------------------------------------------------------

    def show_history(self) -> list[dict[str, Any]]:
        """Fill the *History* panel with every event that touched the selected box."""
        with self.app.lock:
            if self.track is None:
                return []
            rows = edits.history(self.app.session, video_id=self.app.video_id,
                                 track_id=self.track, frame=self.frame)
            self.history_rows = rows
            lines = [f"**History** (track {self.track}, frame {self.frame}, "
                     f"{len(rows)} events)", ""]
            if rows:
                lines += ["| pos | actor | event | before | after |", "|---|---|---|---|---|"]
                lines += [f"| {r['global_position']} | {r['actor']} | {r['event_type']} | "
                          f"{short(r['before'])} | {short(r['after'])} |" for r in rows[-20:]]
            else:
                lines.append("no event touched this box yet (it is the automatic fit)")
            self._set(self.markdown["History"], "content", "\n".join(lines))
            return rows

    def add_note(self, text: str | None = None) -> bool:
        """Write the *Note* text (or ``text``) about the selected track and frame."""
        text = (self.handles["Note"].value if text is None else text).strip()
        if not text:
            self.notify("Note not added", "write something in Note first")
            return False
        with self.app.lock:
            try:
                self.app.add_note(text, self.track, self.frame, self.actor)
            except (WildliftError, StoreError) as error:
                self.notify("Note not added", str(error))
                return False
            self._set(self.handles["Note"], "value", "")
            self.notify("Note added", f"track {self.track}, frame {self.frame}")
            self.app.changed()
            return True

    # -- teardown -------------------------------------------------------------------------

    def close(self, *, remove: bool = True) -> None:
        """Stop playback; with ``remove``, take the session's GUI and scene away."""
        self.playing = False
        self.closed = True
        if self._play_thread is not None and self._play_thread is not threading.current_thread():
            self._play_thread.join(timeout=2.0)
        self.app.forget(self)
        if not remove:
            return
        for handle in [*self.handles.values(), *self.markdown.values(), *self.commands,
                       *(n.frame for n in self.box_nodes.values()), *self.nodes.values(),
                       *self._folders]:
            try:
                handle.remove()
            except Exception:  # already gone
                _log.debug("removing a handle failed")


def _row_key(box: BoxRow) -> tuple[Any, ...]:
    """Everything a drawn box shows of its row."""
    return (box.frame, box.source, box.keyframe, box.reviewed, box.front, box.top, box.left,
            box.center.tobytes(), box.dims.tobytes(), box.quat.tobytes())
