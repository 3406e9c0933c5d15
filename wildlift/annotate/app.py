"""The box tool (docs/architecture.md §7): a viser app whose state lives in events, not in widgets.

`AnnotationApp` serves one video. Every client (browser tab) gets a `ClientSession` with
its own scene and GUI; every GUI action is a method of the session (``set_frame``,
``select_track``, ``drag_end``, ``keyframe("full")``, ...), and every edit calls a
`wildlift.annotate.service` command with the track stream version the client last saw.
After an edit the views are read again and every client is redrawn from them; a stale
version (someone else edited the track first) raises the store's `ConcurrencyError`,
which the session turns into an "Edit refused" notification and a refresh, writing
nothing. A background thread ingests the inbox and polls the log's head every 0.5 s, so
appends by other processes reach every client too.

Give it a held `wildlift.session.Session` (``wildlift annotate`` does: `Session.hold`):
every service call then runs on the held store instead of opening it.

Scene (per client, names under the session's ``root``): ``/points`` (the frame's
pointmap from its depth artifact at model resolution, finite and conf >= 1, evenly
downsampled to at most ``max_points``, coloured from the video frame through
`Cut3rLayout.source_pixels`, the selected animal's mask highlighted and the rest dimmed),
``/boxes/t<N>`` (each box of the frame: 12 edges, a faint clickable fill and the label
``track N · <source>``), ``/gizmo`` (transform controls on the selected box),
``/camera`` (the frame's frustum with its image) and ``/trajectories`` (each track's
centres over the video). Everything is re-centred on the first frame's camera centre
(`AnnotationApp.origin`; the same offset for points, boxes, gizmo, frustum and
trajectories) and the points are sent as float32: viser's default float16 would quantise
coordinates far from the origin.

Edges (the legend is also in the GUI): the four edges of the front face orange, of the
top face blue (an edge of both is orange), the others by provenance: grey for the
automatic fit, magenta for an explicit edit (edited, copied, snapped, proportions,
propagated), light grey and dashed for interpolated boxes (whose front and top edges are
lighter too). Full keyframes are drawn 5 px thick, semantic keyframes 4 px, other boxes
2 px, and keyframes have a more opaque fill; the fill is green when accepted, red when
rejected.

Keyboard: viser 1.1.1 has no raw key events, but it has command-palette commands with
hotkeys (``gui.add_command(label, hotkey=...)``, Ctrl/Cmd+K opens the palette); each
browser client gets them (`HOTKEYS`). W A S D Q E, space and the arrows are left to
viser's camera. Checked in headless Chromium: N on the canvas goes to the next frame,
and typing "n" into the *Note* field does not (the client binds hotkeys with Mantine's
``useHotkeys``, which ignores inputs).

Frame switches: each frame's points, colours and frustum image are cached (LRU of
``cache_frames``); a switch re-sends the cloud with that frame's highlight, the frame's
boxes, the gizmo and the frustum. `benchmarks/app_bench.py` measures it with 100,000
points on a 2-core CPU machine (BENCHMARKS.md, "app"): about 15 ms to a cached frame and
45-60 ms to a frame shown for the first time (depth artifact, unprojection, video
decode); the target is 150 ms.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import orjson
import viser

from store import StoreLockedError
from wildlift import reads
from wildlift.annotate import service as edits
from wildlift.annotate.faces import AXES
from wildlift.annotate.service import EditResult
from wildlift.errors import ConcurrencyError, InputError, StoreError, WildliftError
from wildlift.geometry import matrix_to_quat, quat_normalize
from wildlift.geometry.gravity import up_world
from wildlift.io import rle as rle_io
from wildlift.rt.types import Reconstruction
from wildlift.session import Session, SessionLike, as_session, default_actor

_log = logging.getLogger(__name__)

SNAP_METHODS = ("ransac", "percentile", "track")
MERGE_CHOICES = ("refuse the merge", "this track's box joins", "the other track's box joins")
"""*Where both have a box*: what a merge does at a frame where both tracks have a box."""
EDITED_SOURCES = ("edited", "copied", "snapped", "proportions", "propagated")
FRONT_RGB, TOP_RGB = (255, 140, 0), (30, 120, 255)
FRONT_LIGHT_RGB, TOP_LIGHT_RGB = (255, 200, 140), (150, 190, 255)
AUTO_RGB, EDITED_RGB, INTERPOLATED_RGB = (160, 160, 160), (230, 60, 200), (215, 215, 215)
ACCEPTED_RGB, REJECTED_RGB, FILL_RGB = (40, 200, 80), (220, 30, 30), (200, 200, 200)
HIGHLIGHT_RGB = np.array([255, 235, 60], dtype=np.float32)
THICKNESS = {"full": 5.0, "semantic": 4.0, "none": 2.0}
DASHES = 4
"""Dashes per edge of an interpolated box."""

HOTKEYS: tuple[tuple[str, str, str, str], ...] = (
    ("Go to the next frame", "N", "next_frame", "Next frame"),
    ("Go to the previous frame", "B", "previous_frame", "Previous frame"),
    ("Play or pause", "P", "toggle_play", "Play"),
    ("Make this frame a full keyframe", "K", "keyframe_full", "Keyframe (full)"),
    ("Interpolate back to the previous full keyframe", "I", "interpolate", "Interpolate"),
    ("Accept the selected box", "Y", "accept", "Accept"),
    ("Reject the selected box", "X", "reject", "Reject"),
    ("Stand the box on the ground", "G", "snap", "Snap to ground"),
    ("Undo my last edit, with a compensating event", "U", "undo", "Undo my last edit"),
    ("Show the selected box's history", "H", "show_history", "History"),
)
"""(command label, hotkey, session method, the GUI control it stands for) of the
command-palette commands; their labels differ from the buttons' so that a label names one
element."""

LEGEND = f"""**Legend**

- <span style="color:rgb{FRONT_RGB}">orange</span> edges: the front face;
  <span style="color:rgb{TOP_RGB}">blue</span>: the top face (an edge of both is orange)
- other edges: <span style="color:rgb{AUTO_RGB}">grey</span> automatic fit,
  <span style="color:rgb{EDITED_RGB}">magenta</span> set by a person or a tool
  (edited, copied, snapped, proportions, propagated),
  <span style="color:rgb{INTERPOLATED_RGB}">light grey, dashed</span> interpolated
  between two full keyframes (front and top lighter too)
- thickness: full keyframe 5 px, semantic keyframe 4 px, other boxes 2 px; keyframes
  have a more opaque fill
- fill: <span style="color:rgb{ACCEPTED_RGB}">green</span> accepted,
  <span style="color:rgb{REJECTED_RGB}">red</span> rejected, grey not reviewed
- label `track N · source`; the selected animal's points are bright, the others dimmed;
  thin coloured lines are the tracks' trajectories (the selected one white)
"""

HELP = """**Help**

Every action is an event in the store with the track version you saw; if someone else
changed the track first the edit is refused ("Edit refused") and the view refreshes.

- **Frame**: slider *Frame* picks a sampled frame; *Play* steps through them;
  *Previous frame* / *Next frame*.
- **Track**: dropdown *Track* selects a track (or click a box); *Selected* shows its box
  here (source, keyframe, review, stream version).
- **Gizmo** on the selected box: drag to move or turn it; one *BoxSet* is written when
  you let go.
- **Box**: *Length*, *Width*, *Height* + *Set dimensions*; *Front face*, *Top face*,
  *Left face* + *Label faces* (right-handed: left = top x front); *Keyframe (full)*,
  *Keyframe (semantic)*, *Unset keyframe*; *Interpolate* makes this frame a full
  keyframe so the frames back to the previous full keyframe interpolate; *Copy from
  previous* / *Copy from next* copy the neighbouring box; *Snap method* + *Snap to
  ground*; *Species proportions* (l : w : h of the species, same scale); *Propagate dims
  and orientation* to every frame of the track; *Accept* / *Reject*.
- **Tracks**: *Other track* + *Merge* joins that track into this one; where both have a
  box in a frame (two animals, unless one is rejected) the merge is refused unless
  *Where both have a box* says whose box joins (the other box stays on the other
  track); *Split here* makes this frame onwards a new track (its number is in the notice).
- *Undo my last edit* appends the compensating event (the old box, keyframe mode, face
  labels or verdict), never deletes; merges, splits and edits that made something new
  cannot be undone this way, and an edit someone else has built on is refused.
- *History* lists every event that touched the selected box.
- *Note* + *Add note* writes a note about this track and frame.

**Keyboard** (viser commands; Ctrl/Cmd+K opens the command palette): N next frame,
B previous frame, P play/pause, K keyframe (full), I interpolate, Y accept, X reject,
G snap to ground, U undo my last edit, H history. W A S D Q E, space and the arrows move
the camera (viser).
"""


# --- data read from the views ----------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class BoxRow:
    """One row of the ``boxes`` view with the frame's face labels; centre in world units."""

    frame: int
    track_id: int
    center: np.ndarray  # (3,) world
    dims: np.ndarray  # (3,) l, w, h
    quat: np.ndarray  # (4,) wxyz, box-local to world
    source: str
    keyframe: str
    reviewed: str | None
    front: str
    top: str
    left: str


@dataclasses.dataclass(frozen=True)
class ViewState:
    """The video's boxes, labels and track versions at one head position of the log."""

    head: int
    rows: tuple[BoxRow, ...]
    by_frame: dict[int, tuple[BoxRow, ...]]
    by_track: dict[int, dict[int, BoxRow]]
    versions: dict[int, int]
    """Each track stream's version (0: never edited)."""
    classes: dict[int, str]

    @property
    def tracks(self) -> tuple[int, ...]:
        return tuple(sorted(self.by_track))

    def box(self, track: int | None, frame: int) -> BoxRow | None:
        if track is None:
            return None
        return self.by_track.get(track, {}).get(frame)


@dataclasses.dataclass(frozen=True)
class FrameData:
    """What a frame switch sends, computed once per frame (the LRU cache's values)."""

    frame: int
    points: np.ndarray  # (N, 3) float32, world minus `AnnotationApp.origin`
    colors: np.ndarray  # (N, 3) uint8 from the video frame
    pixels: np.ndarray  # (N,) int32 flat model pixel of each point
    video_pixels: np.ndarray  # (N,) int32 flat video pixel of each point
    point_size: float
    cam2world: np.ndarray  # (4, 4)
    fov: float  # vertical, radians
    aspect: float
    image: np.ndarray | None  # (h, w, 3) uint8, small, for the frustum
    depth_scale: float  # median depth, to size the frustum


@dataclasses.dataclass(frozen=True)
class BoxNodes:
    """The scene handles of one drawn box."""

    frame: Any  # the box's frame node (position, wxyz); the others are its children
    edges: Any
    fill: Any
    label: Any
    text: str


@dataclasses.dataclass(frozen=True)
class OwnEdit:
    """An edit this session made: the stream versions before and after it."""

    what: str
    track_id: int
    frame: int
    stream_id: str
    version_before: int
    version_after: int


class _VideoReader:
    """Decodes sampled frames on demand: forward reads when close ahead, else a seek."""

    def __init__(self, path: Path) -> None:
        self._path = path
        self._capture: cv2.VideoCapture | None = None
        self._next = 0
        self._lock = threading.Lock()

    def read(self, source_frame: int) -> np.ndarray | None:
        with self._lock:
            if self._capture is None:
                self._capture = cv2.VideoCapture(str(self._path))
                self._next = 0
                if not self._capture.isOpened():
                    return None
            capture = self._capture
            if source_frame < self._next or source_frame - self._next > 64:
                capture.set(cv2.CAP_PROP_POS_FRAMES, source_frame)
                self._next = source_frame
            while self._next < source_frame:
                if not capture.grab():
                    return None
                self._next += 1
            ok, bgr = capture.read()
            self._next += 1
            return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if ok else None

    def close(self) -> None:
        with self._lock:
            if self._capture is not None:
                self._capture.release()
                self._capture = None


def _axis(label: str) -> tuple[int, float]:
    """(axis index, sign) of a face label such as '-y'."""
    return "xyz".index(label[1]), 1.0 if label[0] == "+" else -1.0


def _box_edges(dims: np.ndarray, front: str, top: str, dashed: bool
               ) -> tuple[np.ndarray, np.ndarray]:
    """The 12 edges (box-local, (S, 2, 3), split in dashes when ``dashed``) and each
    segment's role: 0 front, 1 top, 2 other."""
    half = np.asarray(dims, dtype=float) / 2
    fa, fs = _axis(front)
    ta, ts = _axis(top)
    segments, roles = [], []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        for s1 in (-1.0, 1.0):
            for s2 in (-1.0, 1.0):
                start = np.zeros(3)
                start[others[0]], start[others[1]] = s1, s2
                start[axis] = -1.0
                end = start.copy()
                end[axis] = 1.0
                fixed = {others[0]: s1, others[1]: s2}
                role = 0 if fixed.get(fa) == fs else 1 if fixed.get(ta) == ts else 2
                a, b = start * half, end * half
                if dashed:
                    cuts = np.linspace(0.0, 1.0, 2 * DASHES + 1)
                    for i in range(0, 2 * DASHES, 2):
                        segments.append([a + (b - a) * cuts[i], a + (b - a) * cuts[i + 1]])
                        roles.append(role)
                else:
                    segments.append([a, b])
                    roles.append(role)
    return np.asarray(segments, dtype=np.float32), np.asarray(roles)


def _palette(track: int) -> tuple[int, int, int]:
    """A stable, distinct colour per track (golden-angle hues)."""
    hue = (track * 137.508) % 360.0
    hsv = np.uint8([[[hue / 2.0, 170, 230]]])
    r, g, b = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0]
    return int(r), int(g), int(b)


def _short(value: Any) -> str:
    """A compact one-line rendering of a history ``before``/``after`` JSON value."""
    if value is None:
        return "—"
    data = orjson.loads(value) if isinstance(value, str) else value

    def rounded(v: Any) -> Any:
        if isinstance(v, float):
            return round(v, 3)
        if isinstance(v, list):
            return [rounded(x) for x in v]
        if isinstance(v, dict):
            return {k: rounded(x) for k, x in v.items()}
        return v

    return orjson.dumps(rounded(data)).decode().replace("|", "/")


# --- the app ----------------------------------------------------------------------------------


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
        with session.reading():
            self.record = reads.video(session, video_id)
            self._recon = reads.reconstruction(session, self.record)
        self.layout = self._recon.layout
        self._video = _VideoReader(self.record.path)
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
                       b.qz, b.source, b.keyframe, b.reviewed, f.front, f.top, f."left"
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
                            col["left"][i] or "+y") for i in range(n))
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


# --- one client -------------------------------------------------------------------------------


class ClientSession:
    """One client's frame, selection, versions seen and own edits, with its GUI and
    scene. Every GUI callback calls one of the public methods, which tests call too."""

    def __init__(self, app: AnnotationApp, client: Any, *, root: str = "") -> None:
        self.app = app
        self.client = client
        self.client_id: int | None = getattr(client, "client_id", None)
        self.name = (f"client-{self.client_id}" if self.client_id is not None
                     else f"test-{root.strip('/') or 'server'}")
        """How notes name the client (``client-<viser client id>``)."""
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
        """Who the session's notes are by: the user and the browser client."""
        return f"{default_actor()}:{self.name}"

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
        with self._folder("Track"):
            h["Track"] = gui.add_dropdown("Track", tracks,
                                          initial_value=str(self.track) if self.track
                                          is not None else tracks[0])
            self.markdown["Selected"] = gui.add_markdown("**Selected**")
        with self._folder("Box"):
            h["Length"] = gui.add_number("Length", 1.0, min=1e-6, step=0.01)
            h["Width"] = gui.add_number("Width", 1.0, min=1e-6, step=0.01)
            h["Height"] = gui.add_number("Height", 1.0, min=1e-6, step=0.01)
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
        for nodes in self.box_nodes.values():
            nodes.frame.remove()
        self.box_nodes = {}
        for box in self.view.by_frame.get(self.frame, ()):
            self.box_nodes[box.track_id] = self._draw_box(box)

    def _draw_box(self, box: BoxRow) -> BoxNodes:
        name = f"{self.root}/boxes/t{box.track_id}"
        interpolated = box.source == "interpolated"
        frame_node = self.scene.add_frame(name, show_axes=False,
                                          position=box.center - self.app.origin,
                                          wxyz=quat_normalize(box.quat))
        segments, roles = _box_edges(box.dims, box.front, box.top, interpolated)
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
                    np.array(_palette(track), dtype=np.uint8), segments.shape).copy())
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
            return None
        return self.drag_end(position, wxyz)

    def drag_end(self, position: Sequence[float], wxyz: Sequence[float]) -> EditResult | None:
        """Set the selected box's centre (gizmo position + origin) and rotation."""
        center = [float(v) for v in np.asarray(position, dtype=float) + self.app.origin]
        quat = [float(v) for v in quat_normalize(np.asarray(wxyz, dtype=float))]
        store, video = self._service()
        frame = self.frame
        return self._edit("Move box", lambda t, v: edits.set_box(
            store, video, t, frame, center=center, quat=quat, expected_version=v))

    def set_dimensions(self, length: float | None = None, width: float | None = None,
                       height: float | None = None) -> EditResult | None:
        h = self.handles
        dims = [float(h["Length"].value if length is None else length),
                float(h["Width"].value if width is None else width),
                float(h["Height"].value if height is None else height)]
        store, video = self._service()
        frame = self.frame
        return self._edit("Set dimensions", lambda t, v: edits.set_box(
            store, video, t, frame, dims=dims, expected_version=v))

    def label_faces(self, front: str | None = None, top: str | None = None,
                    left: str | None = None) -> EditResult | None:
        h = self.handles
        front = front or h["Front face"].value
        top = top or h["Top face"].value
        left = left or h["Left face"].value
        store, video = self._service()
        frame = self.frame
        return self._edit("Label faces", lambda t, v: edits.label_faces(
            store, video, t, frame, front=front, top=top, left=left, expected_version=v))

    def keyframe(self, mode: str) -> EditResult | None:
        """``full``, ``semantic`` or ``none`` (unset)."""
        store, video = self._service()
        frame = self.frame
        return self._edit(f"Keyframe ({mode})", lambda t, v: edits.keyframe(
            store, video, t, frame, mode, expected_version=v))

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
            store, video, t, frame, direction, expected_version=v))

    def snap(self, method: str | None = None) -> EditResult | None:
        method = method or self.handles["Snap method"].value
        store, video = self._service()
        frame = self.frame
        return self._edit(f"Snap to ground ({method})", lambda t, v: edits.snap_ground(
            store, video, t, frame, method, expected_version=v))

    def proportions(self) -> EditResult | None:
        store, video = self._service()
        frame = self.frame
        return self._edit("Species proportions", lambda t, v: edits.proportions(
            store, video, t, frame, expected_version=v))

    def propagate(self) -> EditResult | None:
        store, video = self._service()
        frame = self.frame
        return self._edit("Propagate dims and orientation", lambda t, v: edits.propagate(
            store, video, t, frame, expected_version=v))

    def review(self, verdict: str) -> EditResult | None:
        store, video = self._service()
        frame = self.frame
        return self._edit(verdict.capitalize(), lambda t, v: edits.review(
            store, video, t, frame, verdict, expected_version=v))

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
            store, video, t, frame, expected_version=v))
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
                                          expected_version=own.version_after)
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
                          f"{_short(r['before'])} | {_short(r['after'])} |" for r in rows[-20:]]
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
