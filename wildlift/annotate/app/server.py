"""The app: one video served to every client from a held store session (see the package)."""


from __future__ import annotations

import collections
import logging
import math
import secrets
import threading
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
import viser

from store import StoreLockedError
from wildlift import reads
from wildlift.annotate import service as edits
from wildlift.annotate.app.client import ClientSession
from wildlift.annotate.app.scene import HIGHLIGHT_RGB
from wildlift.annotate.app.state import BoxRow, FrameData, VideoReader, ViewState
from wildlift.errors import InputError
from wildlift.geometry.gravity import up_world
from wildlift.io import rle as rle_io
from wildlift.rt.types import Reconstruction
from wildlift.session import Session, SessionLike, as_session

_log = logging.getLogger(__name__)


def check_video(store: SessionLike, video_id: str) -> None:
    """Refuse, before any server starts, a video the tool cannot show: not in the store,
    its file moved, no reconstruction, or no boxes."""
    session = as_session(store)
    with session.reading():
        reads.reconstruction(session, reads.video(session, video_id))
        if not session.rows("SELECT count(*) AS n FROM boxes WHERE video_id = ?",
                            [video_id])[0]["n"]:
            raise InputError(f"video {video_id!r} has no boxes; run `wildlift fit` first")


class AnnotationApp:
    """The human-in-the-loop box tool for ``video_id`` on ``server``.

    ``max_points`` bounds the cloud sent per frame, ``cache_frames`` the frames whose
    points stay in memory, ``poll_s`` the interval of the thread that ingests the inbox and
    watches the log's head (None: no thread; call `poll_once`)."""

    def __init__(self, session: Session, video_id: str, server: viser.ViserServer, *,
                 max_points: int = 100_000, cache_frames: int = 32,
                 poll_s: float | None = 0.5) -> None:
        if max_points < 1:
            raise InputError(f"max_points must be positive, got {max_points}")
        self.session = session
        """The store session every read and edit of the app goes through (a held one)."""
        self.store_path = session.path
        self.video_id = video_id
        self.server = server
        self.max_points = int(max_points)
        self.cache_frames = max(1, int(cache_frames))
        self.lock = threading.RLock()
        """Serialises edits, reloads and redraws of every session."""
        self.run_id = secrets.token_hex(2)
        """Tells this server's tabs from another run's in the history (viser numbers its
        clients from 0 each run)."""
        with session.reading():
            self.record = reads.video(session, video_id)
            self._recon = reads.reconstruction(session, self.record)
        self.layout = self._recon.layout
        self._video = VideoReader(self.record.path)
        self._source_pixels = self.layout.source_pixels()
        self.frames: tuple[int, ...] = tuple(f.frame for f in self.record.frames)
        self._source_frame = {f.frame: f.source_frame for f in self.record.frames}
        times = np.array([f.t for f in self.record.frames], dtype=float)
        step = float(np.median(np.diff(times))) if len(times) > 1 else 0.2
        self.play_period_s = min(1.0, max(0.1, step))
        self._cache: collections.OrderedDict[int, FrameData] = collections.OrderedDict()
        self._cache_lock = threading.Lock()
        self._masks: dict[int, dict[int, str]] = {}
        first = self.load_reconstruction(self.frames[0])
        self.origin = np.array(first.cam2world[:3, 3], dtype=float)
        """The scene origin in world units (the first frame's camera centre): the scene
        shows world - origin; edits add it back."""
        self.up = self._up_direction(first)
        self._initial_camera(first)
        self.view = self._read_view()
        if not self.view.rows:
            check_video(session, video_id)  # says why
        self._sessions: dict[int, ClientSession] = {}
        self._test_sessions: list[ClientSession] = []
        self._test_counter = 0
        self._stop = threading.Event()
        self._poller: threading.Thread | None = None
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        if poll_s is not None:
            self._poller = threading.Thread(target=self._poll_loop, args=(poll_s,),
                                            name="annotate-poll", daemon=True)
            self._poller.start()

    # -- reading -------------------------------------------------------------------------------

    def load_reconstruction(self, frame: int) -> Reconstruction:
        """The frame's reconstruction (depth, conf, camera) from its depth artifact."""
        if frame not in self._recon.cameras:
            raise InputError(f"video {self.video_id!r} has no frame {frame}")
        return self._recon.load(frame)

    def _initial_camera(self, first: Reconstruction) -> None:
        """New clients look at the first frame from a little behind and above its camera,
        the gimbal's up (or the camera's -y) up."""
        data = self.frame_data(self.frames[0])
        centre = first.cam2world[:3, 3] - self.origin
        forward = first.cam2world[:3, 2]
        target = np.median(data.points, axis=0) if len(data.points) else centre + forward
        distance = max(float(np.linalg.norm(target - centre)), 1e-6)
        camera = self.server.initial_camera
        camera.up = self.up
        camera.position = centre + (self.up - forward) * 0.15 * distance
        camera.look_at = target

    def _up_direction(self, first: Reconstruction) -> np.ndarray:
        rows = self._query("SELECT gimbal_pitch, gimbal_roll FROM frames WHERE video_id = ? "
                           "ORDER BY frame LIMIT 1", [self.video_id])
        if rows and rows[0]["gimbal_pitch"] is not None:
            return up_world(first.cam2world, rows[0]["gimbal_pitch"],
                            rows[0]["gimbal_roll"] or 0.0)
        return -first.cam2world[:3, 1]  # OpenCV: the first camera's -y

    def _query(self, sql: str, params: Sequence[Any]) -> list[dict[str, Any]]:
        return self.session.rows(sql, params)

    def _read_view(self) -> ViewState:
        prefix = f"track:{self.video_id}:"
        with self.session.reading() as opened:
            head = opened.head_position()  # first: a later append triggers another read
            table = opened.query("""
                SELECT b.frame, b.track_id, b.cx, b.cy, b.cz, b.l, b.w, b.h, b.qw, b.qx, b.qy,
                       b.qz, b.source, b.keyframe, b.reviewed, f.front, f.top, f."left",
                       b.confidence
                FROM boxes b LEFT JOIN face_labels f USING (video_id, track_id, frame)
                WHERE b.video_id = ? ORDER BY b.track_id, b.frame""", [self.video_id])
            streams = opened.query("SELECT stream_id, version FROM streams WHERE "
                                   "starts_with(stream_id, ?)", [prefix]).to_pylist()
            classes = reads.track_classes(self.session, self.video_id)
        n = table.num_rows
        col = {name: table.column(name).to_numpy(zero_copy_only=False)
               for name in table.column_names}
        center = np.column_stack([col["cx"], col["cy"], col["cz"]]).astype(float)
        dims = np.column_stack([col["l"], col["w"], col["h"]]).astype(float)
        quat = np.column_stack([col["qw"], col["qx"], col["qy"], col["qz"]]).astype(float)
        rows = tuple(BoxRow(int(col["frame"][i]), int(col["track_id"][i]), center[i], dims[i],
                            quat[i], str(col["source"][i]), str(col["keyframe"][i] or "none"),
                            col["reviewed"][i], col["front"][i] or "+x", col["top"][i] or "+z",
                            col["left"][i] or "+y", _number(col["confidence"][i]))
                     for i in range(n))
        by_frame: dict[int, list[BoxRow]] = {}
        by_track: dict[int, dict[int, BoxRow]] = {}
        for r in rows:
            by_frame.setdefault(r.frame, []).append(r)
            by_track.setdefault(r.track_id, {})[r.frame] = r
        versions = {}
        for s in streams:
            tail = s["stream_id"][len(prefix):]
            if tail.isdigit():
                versions[int(tail)] = int(s["version"])
        with self._cache_lock:
            self._masks.clear()  # merges and splits move masks between tracks
        return ViewState(head, rows, {f: tuple(v) for f, v in by_frame.items()}, by_track,
                         versions, classes)

    def frame_data(self, frame: int) -> FrameData:
        """The frame's cloud, colours and camera: cached (LRU), computed on a miss."""
        with self._cache_lock:
            if frame in self._cache:
                self._cache.move_to_end(frame)
                return self._cache[frame]
        data = self._compute_frame(frame)
        with self._cache_lock:
            self._cache[frame] = data
            while len(self._cache) > self.cache_frames:
                self._cache.popitem(last=False)
        return data

    def _compute_frame(self, frame: int) -> FrameData:
        recon = self.load_reconstruction(frame)
        world = recon.points_world().reshape(-1, 3)  # (H' W', 3)
        keep = np.isfinite(world).all(axis=1) & (recon.conf.reshape(-1) >= 1.0)
        keep &= np.isfinite(recon.depth.reshape(-1)) & (recon.depth.reshape(-1) > 0)
        pixels = np.flatnonzero(keep)
        n_valid = len(pixels)
        if n_valid > self.max_points:  # deterministic, even over the image
            pixels = pixels[np.round(np.linspace(0, n_valid - 1, self.max_points)).astype(
                np.int64)]
        points = (world[pixels] - self.origin).astype(np.float32)
        video_pixels = self._source_pixels[pixels]
        index = np.int32 if self.layout.width * self.layout.height < 2**31 else np.int64
        pixels, video_pixels = pixels.astype(index), video_pixels.astype(index)
        rgb = self._video.read(self._source_frame[frame])
        if rgb is not None and rgb.shape[:2] == (self.layout.height, self.layout.width):
            colors = np.ascontiguousarray(rgb.reshape(-1, 3)[video_pixels])
        else:
            rgb = None
            colors = np.full((len(pixels), 3), 180, dtype=np.uint8)
        depth = recon.depth.reshape(-1)[pixels]
        z = float(np.median(depth)) if len(depth) else 1.0
        fx, fy = float(recon.K[0, 0]), float(recon.K[1, 1])
        stride = math.sqrt(max(n_valid, 1) / max(len(pixels), 1))
        w_model, h_model = self.layout.model
        return FrameData(frame, points, colors, pixels, video_pixels,
                         point_size=z / fx * stride, cam2world=recon.cam2world,
                         fov=2.0 * math.atan(h_model / (2.0 * fy)), aspect=w_model / h_model,
                         image=self._frustum_image(rgb), depth_scale=z)

    def _frustum_image(self, rgb: np.ndarray | None, width: int = 192) -> np.ndarray | None:
        """The model's crop of the frame, ``width`` pixels wide."""
        if rgb is None:
            return None
        sx, sy = self.layout.scale
        x0, y0 = self.layout.crop
        w, h = self.layout.model
        crop = rgb[int(round(y0 / sy)):int(round((y0 + h) / sy)),
                   int(round(x0 / sx)):int(round((x0 + w) / sx))]
        height = max(1, int(round(width * h / w)))
        return cv2.resize(crop, (width, height), interpolation=cv2.INTER_AREA)

    def mask_rle(self, frame: int, track: int | None) -> str | None:
        """The RLE counts of the track's tracked detection at the frame (None if none)."""
        if track is None:
            return None
        with self._cache_lock:
            known = self._masks.get(frame)
        if known is None:
            # Through the box's detection: after a merge or split a track's masks are
            # those of the tracker's tracks its boxes were fitted to.
            rows = self._query("SELECT b.track_id, d.rle FROM boxes b JOIN detections d ON "
                               "d.video_id = b.video_id AND d.frame = b.frame AND d.track_id "
                               "= b.det_track_id WHERE b.video_id = ? AND b.frame = ? AND "
                               "d.dropped IS NULL ORDER BY d.det_id", [self.video_id, frame])
            known = {}
            for r in rows:
                known.setdefault(r["track_id"], r["rle"])
            with self._cache_lock:
                self._masks[frame] = known
        return known.get(track)

    def highlighted_colors(self, data: FrameData, track: int | None) -> np.ndarray:
        """The frame's colours with the track's mask points bright and the rest dimmed."""
        counts = self.mask_rle(data.frame, track)
        if counts is None:
            return data.colors
        mask = rle_io.decode({"size": [self.layout.height, self.layout.width],
                              "counts": counts}).reshape(-1)
        selected = mask[data.video_pixels]
        if not selected.any():
            return data.colors
        out = (data.colors.astype(np.float32) * 0.35).astype(np.uint8)
        bright = data.colors[selected].astype(np.float32) * 0.55 + HIGHLIGHT_RGB * 0.45
        out[selected] = np.clip(bright, 0, 255).astype(np.uint8)
        return out

    # -- sessions ------------------------------------------------------------------------------

    def _connect(self, client: viser.ClientHandle) -> None:
        session = ClientSession(self, client)
        with self.lock:
            self._sessions[client.client_id] = session

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self.lock:
            session = self._sessions.pop(client.client_id, None)
        if session is not None:
            session.close(remove=False)

    def session_for_tests(self) -> ClientSession:
        """A session on the server's own GUI and scene (``server.gui``, ``server.scene``),
        under a scene root of its own: drive it from Python, no browser needed."""
        with self.lock:
            self._test_counter += 1
            session = ClientSession(self, self.server, root=f"/test{self._test_counter}")
            self._test_sessions.append(session)
        return session

    def sessions(self) -> list[ClientSession]:
        """The sessions of every connected client (`ViserServer.get_clients`), then the
        test sessions."""
        with self.lock:
            live = [self._sessions[i] for i in self.server.get_clients() if i in self._sessions]
            return live + [s for s in self._test_sessions if not s.closed]

    def forget(self, session: ClientSession) -> None:
        with self.lock:
            if session in self._test_sessions:
                self._test_sessions.remove(session)

    def changed(self) -> None:
        """Read the views again and redraw every client from them."""
        with self.lock:
            self.view = self._read_view()
            for session in self.sessions():
                try:
                    session.refresh()
                except Exception:  # one broken client must not stop the others
                    _log.exception("refreshing client %s failed", session.client_id)

    def head_now(self) -> int:
        """Ingest the inbox (other processes' appends), then the log's head position."""
        try:
            with self.session.writing(wait_s=0.0) as store:
                store.ingest_inbox()
                return store.head_position()
        except StoreLockedError:
            with self.session.reading() as opened:
                return opened.head_position()

    def poll_once(self) -> bool:
        """Refresh every client if the log moved since the last read; whether it did."""
        with self.lock:
            if self.head_now() == self.view.head:
                return False
            self.changed()
            return True

    def _poll_loop(self, interval_s: float) -> None:
        while not self._stop.wait(interval_s):
            try:
                self.poll_once()
            except Exception:  # keep serving; the next pass retries
                _log.exception("polling %s failed", self.store_path)

    def close(self) -> None:
        """Stop the poller and every session's playback (the server is the caller's)."""
        self._stop.set()
        if self._poller is not None:
            self._poller.join()
            self._poller = None
        for session in list(self._sessions.values()) + list(self._test_sessions):
            session.close(remove=False)
        self._video.close()

    # -- edit helpers that are not single service commands ---------------------------------------

    def add_note(self, text: str, track: int | None, frame: int | None, actor: str) -> None:
        """A note about the video (`wildlift.annotate.service.add_note`)."""
        edits.add_note(self.session, self.video_id, text, track_id=track, frame=frame,
                       actor=actor)


def _number(value: Any) -> float | None:
    """A nullable DOUBLE column's value (None, NaN or a number) as a float or None."""
    return None if value is None or value != value else float(value)
