"""The report of a viewpoint run, for the ecologist who reads it: per track a filmstrip, a
quality heatmap, the unfolded box and a coverage pie; per video the occlusion heatmap; one
self-contained index.html (no server, no script, relative links) with the tracking and
coverage summaries, where to fly next, what every number means with the thresholds the run
used, and a per-face table beside each track's pictures.

Exemplar crops come from the video itself, cut around the box's projection.
"""

from __future__ import annotations

import dataclasses
import html
import json
import math
import multiprocessing
import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from wildlift.errors import InputError
from wildlift.geometry import project
from wildlift.reads import video as load_video
from wildlift.rt.video import read_frames
from wildlift.session import as_session
from wildlift.viewpoint import plots
from wildlift.viewpoint.coverage import GradeSettings
from wildlift.viewpoint.directions import by_compass, on_the_animal
from wildlift.viewpoint.service import Scene, ViewpointSettings, load_scene
from wildlift.viewpoint.visibility import VIEW_FACES, QualitySettings
from wildlift.views.annotate import track_classes


def place_exemplars(
    exemplars: Mapping[str, Sequence[int]], score: Mapping[tuple[str, int], float]
) -> tuple[dict[str, list[int]], dict[str, list[tuple[int, str]]]]:
    """Show each exemplar frame of one track once: under the face it shows best.

    exemplars: face -> its exemplar frames, best first (a frame may be an exemplar of
    several faces: a three-quarter view shows a flank and the top); score: (face, frame) ->
    how well the frame shows the face, the exemplars' own ranking Q (1 - O / 100). Returns
    (shown: face -> the frames drawn in its row, in rank order; elsewhere: face -> [(frame,
    the face whose row draws it)]). Ties go to the face named first in ``exemplars``.
    """
    home: dict[int, str] = {}
    for face, frames in exemplars.items():
        for frame in frames:
            best = home.get(frame)
            if best is None or score[face, frame] > score[best, frame]:
                home[frame] = face
    shown = {face: [f for f in frames if home[f] == face] for face, frames in exemplars.items()}
    elsewhere = {face: [(f, home[f]) for f in frames if home[f] != face]
                 for face, frames in exemplars.items()}
    return shown, elsewhere


def _crop(scene: Scene, row: int, rgb: np.ndarray, margin: float = 0.15) -> np.ndarray:
    """The part of the frame around the box of ``row``, ``margin`` of its size added."""
    uv, depth = project(scene.boxes[row:row + 1].corners()[0], scene.cam2world[row],
                        scene.K[row])
    if np.any(depth <= 0):
        return rgb
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    pad = margin * (hi - lo) + 4
    x0, y0 = np.maximum(np.floor(lo - pad).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(hi + pad).astype(int), [rgb.shape[1], rgb.shape[0]])
    if x1 <= x0 or y1 <= y0:
        return rgb
    return np.ascontiguousarray(rgb[y0:y1, x0:x1])


def write_report(store_path: Path, video_id: str, directory: Path, *,
                 workers: int | None = None) -> Path:
    """Draw the pictures of the video's latest viewpoint run into ``directory`` and
    return its index.html. ``workers``: processes that draw the pictures (default one per
    CPU, at most 4; 1 draws them in this process)."""
    with as_session(store_path).reading() as opened:
        if not opened.query("SELECT 1 FROM coverage WHERE video_id = ? LIMIT 1",
                            [video_id]).num_rows:
            raise _no_run(video_id)
    # The workers start now, so that their imports overlap the reading of the store.
    with _Painter(default_workers() if workers is None else workers) as painter:
        return _write_report(store_path, video_id, Path(directory), painter)


def _no_run(video_id: str) -> InputError:
    return InputError(f"video {video_id!r} has no viewpoint run; run `wildlift viewpoints` "
                      "first")


def _write_report(store_path: Path, video_id: str, directory: Path, painter: _Painter) -> Path:
    with as_session(store_path).reading() as opened:
        coverage = opened.query("SELECT * FROM coverage WHERE video_id = ? ORDER BY track_id",
                                [video_id]).to_pylist()
        if not coverage:
            raise _no_run(video_id)
        runs = opened.query("SELECT run_id, settings, as_of_position, recorded_at FROM "
                            "viewpoint_runs WHERE video_id = ? AND run_id = ?",
                            [video_id, coverage[0]["run_id"]]).to_pylist()
        faces = opened.query("SELECT track_id, frame, face, q, visible, occlusion_pct "
                             "FROM face_visibility WHERE video_id = ? ORDER BY track_id, "
                             "frame", [video_id]).to_pylist()
        exemplars = opened.query("SELECT track_id, face, rank, frame, q FROM exemplars WHERE "
                                 "video_id = ? ORDER BY track_id, face, rank",
                                 [video_id]).to_pylist()
        per_frame = opened.query("SELECT track_id, frame, dominant_face, occlusion_pct FROM "
                                 "frame_viewpoints WHERE video_id = ? ORDER BY track_id, "
                                 "frame", [video_id]).to_pylist()
        summary = _tracking_summary(opened, video_id)
        face_rows = opened.query("SELECT * FROM face_summary WHERE video_id = ? ORDER BY "
                                 "track_id", [video_id]).to_pylist()
        suggestions = opened.query("SELECT * FROM viewpoint_suggestions WHERE video_id = ? "
                                   "ORDER BY track_id", [video_id]).to_pylist()
        # As people left the tracks: a split's new track has its tracker track's class.
        classes = track_classes(opened, video_id)
    if not runs:
        raise InputError(f"video {video_id!r}: the viewpoint run shown in the views is not in "
                         "viewpoint_runs; run `wildlift viewpoints` again")
    run = runs[0]
    settings = _recorded_settings(run["settings"])
    tracks = [c["track_id"] for c in coverage]
    name_of = {t: _track_name(t, classes.get(t)) for t in tracks}
    faces_of, exemplars_of, per_frame_of = (_by_track(rows) for rows in
                                            (faces, exemplars, per_frame))

    # Each exemplar frame once per track, under the face it shows best (see place_exemplars).
    placed = {}
    for track in tracks:
        score = {(r["face"], r["frame"]): (r["q"] or 0.0)
                 * (1.0 - (r["occlusion_pct"] or 0.0) / 100.0) for r in faces_of.get(track, ())}
        ranked = {f: [e["frame"] for e in exemplars_of.get(track, ()) if e["face"] == f]
                  for f in VIEW_FACES}
        placed[track] = place_exemplars(ranked, score)
    crops = _crops(store_path, video_id, {(frame, track) for track, (shown, _) in placed.items()
                                          for frames in shown.values() for frame in frames})

    directory.mkdir(parents=True, exist_ok=True)
    frames_all = sorted({r["frame"] for r in faces})
    col = {f: i for i, f in enumerate(frames_all)}
    occlusion = np.full((len(tracks), len(frames_all)), np.nan)
    for k, track in enumerate(tracks):
        for r in per_frame_of.get(track, ()):
            if r["occlusion_pct"] is not None:
                occlusion[k, col[r["frame"]]] = r["occlusion_pct"]
    pending: list[tuple[_Section, list[Callable[[], list[Path]]]]] = []
    for c in coverage:
        track = c["track_id"]
        mine = faces_of.get(track, [])
        frames = np.array(sorted({r["frame"] for r in mine}))
        index = {f: i for i, f in enumerate(frames)}
        q = np.full((len(frames), 5), np.nan)
        for r in mine:
            if r["visible"]:
                q[index[r["frame"]], VIEW_FACES.index(r["face"])] = r["q"]
        agg = np.array([np.nanmax(q[:, f]) if np.any(np.isfinite(q[:, f])) else np.nan
                        for f in range(5)])
        agg[[f in c["never_seen"] for f in VIEW_FACES]] = np.nan
        q_of = {(e["face"], e["frame"]): e["q"] for e in exemplars_of.get(track, ())}
        shown, elsewhere = placed[track]
        ex = {f: [(fr, q_of[f, fr], crops[fr, track]) for fr in shown[f]
                  if (fr, track) in crops] for f in VIEW_FACES}
        drawn = {(f, fr) for f, items in ex.items() for fr, _, _ in items}
        also = {f: [(fr, q_of[f, fr], under) for fr, under in elsewhere[f]
                    if (under, fr) in drawn] for f in VIEW_FACES}
        dominant = {r["frame"]: r["dominant_face"] for r in per_frame_of.get(track, ())}
        timeline = np.array([VIEW_FACES.index(dominant[f]) if dominant.get(f) else -1
                             for f in frames])
        stem = f"track-{track}"
        who = f"{name_of[track]} · video {video_id}"
        drawing = [
            painter.draw(plots.filmstrip, directory / f"{stem}-filmstrip",
                         title=f"{who}\ngrade {c['grade']}, diversity {c['diversity']:.2f}",
                         faces=VIEW_FACES, exemplars=ex, timeline_frames=frames,
                         timeline_dominant=timeline, missing=list(c["never_seen"]),
                         elsewhere=also),
            painter.draw(plots.quality_heatmap, directory / f"{stem}-quality",
                         title=f"{who}\nquality Q of each face, frame by frame",
                         faces=VIEW_FACES, frames=frames, quality=q),
            painter.draw(plots.unfolded_box, directory / f"{stem}-box",
                         title=f"{who}\nbest Q of each face", faces=VIEW_FACES, quality=agg),
            painter.draw(plots.coverage_pie, directory / f"{stem}-coverage",
                         title=f"{who}\nshare of the views per face, diversity "
                               f"{c['diversity']:.2f}",
                         faces=VIEW_FACES,
                         coverage=np.array([c[f"c_{f}"] for f in VIEW_FACES])),
        ]
        never = ", ".join(c["never_seen"]) or "none"
        mine_suggested = [s for s in suggestions if s["track_id"] == track]
        body = [
            f"<p>Grade {html.escape(c['grade'])} ({c['n_covered']} of 5 faces covered), never "
            f"seen: {html.escape(never)}, mean effective visibility "
            f"{html.escape(_number(c['mean_e']))}"
            f"{', hard to photograph' if c['hard_to_photograph'] else ''}.</p>",
            _face_table([r for r in face_rows if r["track_id"] == track]),
            f"<h3>Where to fly next for {html.escape(name_of[track])}</h3>",
            _suggestion_table(mine_suggested, face_rows, settings.grades, classes, per_track=True)
            if mine_suggested else "<p>Every face is covered: nothing left to capture.</p>",
        ]
        pending.append((_Section(name_of[track], [], _TRACK_CAPTION, "\n".join(body),
                                 anchor=stem), drawing))
    occlusion_section = _Section(
        "Occlusion by other animals", [], "Share (%) of each animal's visible faces hidden "
        "behind other animals' boxes, frame by frame; grey: the animal is not in that frame.",
        anchor="occlusion")
    pending.insert(0, (occlusion_section, [painter.draw(
        plots.occlusion_heatmap, directory / "occlusion",
        title=f"Video {video_id}: share of each animal's visible faces hidden by other animals",
        track_labels=[name_of[t] for t in tracks], frames=np.array(frames_all),
        occlusion=occlusion)]))
    painter.finish()
    for section, drawing in pending:
        section.paths = [p for done in drawing for p in done()]
    top = [
        _Section("Tracking summary", [], "", _tracking_html(video_id, summary),
                 anchor="tracking"),
        _Section("Coverage per track", [], "", _link_to_terms()
                 + _coverage_html(coverage, classes), anchor="coverage"),
        _Section("Where to fly next", [], "", _suggestions_html(suggestions, face_rows,
                                                                settings, classes),
                 anchor="suggestions"),
        _Section("How to read this report", [], "", _terms_html(settings, run),
                 anchor="terms"),
    ]
    return _write_page(directory, f"WildLIFT-V viewpoint report: video {video_id}",
                       [*top, *(section for section, _ in pending)])


def _by_track(rows: list[dict[str, Any]]) -> dict[int, list[dict[str, Any]]]:
    out: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        out.setdefault(r["track_id"], []).append(r)
    return out


class _Painter:
    """Draws the pictures with ``workers`` processes: this one and ``workers - 1`` spawned
    helpers, started at once so that their imports overlap the reading. ``draw`` queues a
    picture and returns a callable for its paths, valid after ``finish``."""

    def __init__(self, workers: int) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._jobs: list[tuple[Future | None, Callable[..., list[Path]], Path, dict]] = []
        self._paths: list[list[Path] | None] = []
        if workers > 1:
            # spawn, as the rest of WildLIFT: forking this process would copy the threads
            # DuckDB, Arrow and OpenCV run.
            self._pool = ProcessPoolExecutor(workers - 1,
                                             mp_context=multiprocessing.get_context("spawn"))
            for _ in range(workers - 1):
                self._pool.submit(plots.face_colours, ())  # each helper imports plots

    def draw(self, picture: Callable[..., list[Path]], out: Path,
             **kwargs: Any) -> Callable[[], list[Path]]:
        future = None if self._pool is None else self._pool.submit(picture, out, **kwargs)
        k = len(self._jobs)
        self._jobs.append((future, picture, out, kwargs))
        self._paths.append(None)
        return lambda: self._paths[k]  # type: ignore[return-value]

    def finish(self) -> None:
        """Draw here, from the last, every picture no helper has started (the helpers take
        them from the first), then wait for the helpers'."""
        order = range(len(self._jobs))
        for k in order if self._pool is None else reversed(order):
            future, picture, out, kwargs = self._jobs[k]
            if future is None or future.cancel():
                self._paths[k] = picture(out, **kwargs)
        for k, (future, *_) in enumerate(self._jobs):
            if self._paths[k] is None and future is not None:
                self._paths[k] = future.result()

    def __enter__(self) -> _Painter:
        return self

    def __exit__(self, kind: Any, *_: Any) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=kind is None, cancel_futures=kind is not None)


def default_workers() -> int:
    """Processes ``write_report`` draws with by default: one per CPU it may run on, at most 4
    (a report has a few dozen pictures)."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(4, cpus or 1))


def _crops(store_path: Path, video_id: str,
           wanted: set[tuple[int, int]]) -> dict[tuple[int, int], np.ndarray]:
    """The crop of each (frame, track) in ``wanted``, decoding each frame once."""
    scene = load_scene(store_path, video_id)
    row_of = {(int(f), int(t)): i for i, (f, t) in enumerate(zip(scene.frames,
                                                                  scene.track_ids, strict=True))}
    record = load_video(store_path, video_id)
    by_frame: dict[int, list[int]] = {}
    for frame, track in wanted:
        by_frame.setdefault(frame, []).append(track)
    crops = {}
    for vf in read_frames(record.path, [f for f in record.frames if f.frame in by_frame]):
        for track in by_frame[vf.frame]:
            row = row_of.get((vf.frame, track))
            if row is not None:
                crops[vf.frame, track] = _crop(scene, row, vf.rgb)
    return crops


def _track_name(track: int, cls: str | None) -> str:
    return f"Track {int(track)} · {cls}" if cls else f"Track {int(track)}"


def _recorded_settings(text: str) -> ViewpointSettings:
    """The settings a run recorded (``viewpoint_runs.settings``), every field required:
    the page prints the thresholds the run used, never today's defaults."""
    raw = json.loads(text)

    def build(cls: type, values: dict[str, Any], where: str) -> Any:
        missing = [f.name for f in dataclasses.fields(cls) if f.name not in values]
        if missing:
            raise InputError(f"the viewpoint run recorded no {where} {', '.join(missing)}; run "
                             "`wildlift viewpoints` again")
        return cls(**{f.name: tuple(values[f.name]) if isinstance(values[f.name], list)
                      else values[f.name] for f in dataclasses.fields(cls)})

    top = {k: v for k, v in raw.items() if k not in ("quality", "grades")}
    return build(ViewpointSettings, {**top, "quality": build(QualitySettings,
                                                             raw.get("quality", {}), "quality"),
                                     "grades": build(GradeSettings, raw.get("grades", {}),
                                                     "grades")}, "setting")


# ----------------------------------------------------------------------------- the words

_TRACK_CAPTION = (
    "Filmstrip: the best frames of each face, each frame once, under the face it shows best "
    "(\"also\" names the other faces it shows); under it, the face seen best in each frame. "
    "Quality heatmap: Q of every face in every frame of the track (black: not visible). "
    "Unfolded box: the best Q of each face, seen from above with the head up. Pie: how the "
    "frames' views share out among the faces. Each picture's PDF is linked above.")


def _pct(share: float) -> str:
    return f"{100 * share:g} %"


def _terms_html(s: ViewpointSettings, run: dict[str, Any]) -> str:
    """What every number of the page means, with the thresholds this run used."""
    q, g = s.quality, s.grades
    esc = html.escape
    angle = math.degrees(math.acos(q.visible_threshold))
    frame_grades = "; ".join(f"<b>{letter}</b>: Q at least {least:g} and at most {most:g} % "
                             "of the face hidden" for letter, least, most
                             in zip("ABC", g.frame_q, g.frame_occlusion, strict=True))
    track_grades = "; ".join(f"<b>{letter}</b>: at least {least} of the 5 faces covered"
                             for letter, least in zip("ABC", g.track_grades, strict=True))
    recorded = run["recorded_at"]
    when = recorded.strftime("%Y-%m-%d %H:%M UTC") if hasattr(recorded, "strftime") else recorded
    per_frame = [
        ("faces", "Faces",
         "Each animal is a box with five faces a drone can see: <b>front</b> (the head end), "
         "<b>back</b> (the tail end), the <b>left</b> and <b>right</b> flanks, and the "
         "<b>top</b> (its back). The underside is never seen from the air. Which end is the "
         "head comes from the box's face labels."),
        ("visible", "Visible",
         f"A face is visible in a frame when it turns towards the camera: the angle between "
         f"the face's outward direction and the line to the camera is under {angle:.0f}° "
         f"(its cosine above {q.visible_threshold:g})."),
        ("q", "Quality Q",
         "How good a picture of the face the frame is, from 0 to 1: Q = (V + A + D + R) / 4, "
         "the mean of four scores, each from 0 to 1, and 0 for a face that is not visible. "
         "<b>V</b>, viewing angle: 1 when the camera looks straight at the face, falling to "
         f"0 edge-on. <b>A</b>, size: the face's area in the picture; 1 once it covers "
         f"{_pct(q.area_reference)} of the image. <b>D</b>, centring: 1 at the centre of "
         "the image, 0 in its corners. <b>R</b>, foreshortening: 1 when the face keeps its "
         "true proportions in the picture, less the more a slanting view squashes it. On "
         "the simulator, a clean, head-on, well-sized view of a flank scores 0.7 to 0.85 "
         "and a grazing one 0.3 to 0.4."),
        ("o", "Occlusion O",
         f"The share (%) of a face hidden behind other animals, from {s.grid} x {s.grid} "
         "sight lines from the camera to points spread over the face, tested against the "
         "other animals' boxes. Vegetation is not counted; a box is larger than the body, "
         "so O errs high."),
        ("e", "Effective visibility E",
         "E = V (1 - O / 100), from 0 to 1: the viewing-angle score V less the share that "
         "other animals hide. A face seen straight on but half hidden has E 0.5."),
        ("frame-grade", "Grade of a face in a frame",
         f"{frame_grades}; <b>F</b>: anything less, and every face that is not visible."),
        ("best-face", "Face seen best",
         "In each frame, the visible face with the highest Q (the filmstrip's timeline)."),
    ]
    per_track = [
        ("coverage", "Coverage of a face",
         "The share of the track's frames in which the face is visible. The pie shows the "
         "five coverages as shares of their sum."),
        ("diversity", "Diversity",
         "How evenly the track's views spread over the five faces, from 0 (every view shows "
         "the same single face) to 1 (all five seen equally often): the Shannon entropy of "
         "the pie's shares divided by its largest possible value, ln 5."),
        ("covered", "Covered, never seen",
         f"A face is <b>covered</b> when at least one frame shows it with Q of {g.covered_q:g} "
         f"or more, and <b>never seen</b> when no frame reaches Q {g.never_seen_q:g}; a face "
         "in between was seen, but never well."),
        ("track-grade", "Grade of a track",
         f"By the number of faces covered: {track_grades}; <b>F</b>: fewer."),
        ("best-frame", "Best and worst frame of a face",
         "The frames with the face's highest and lowest E."),
        ("occluder", "Primary occluder",
         "The animal that hides the most of this one's faces over the flight."),
        ("hard", "Hard to photograph",
         f"The mean E over the visible faces of all the track's frames is under "
         f"{g.hard_to_photograph:g}."),
        ("occluded", "Consistently occluded",
         f"In more than half of the frames that show the face, more than "
         f"{g.consistently_occluded_pct:g} % of it is hidden."),
        ("exemplars", "Exemplars (the filmstrip)",
         f"Up to {g.exemplars} frames per face, best first by Q (1 - O / 100), at least "
         f"{g.min_separation} frames apart; a frame needs {g.never_seen_q:g} by that measure, "
         "so a face hidden or poor in every frame has none (\"no clear frame\"). A frame "
         "that is an exemplar of several faces is drawn once, under the face it shows best "
         "by the same measure (a flank half hidden behind another animal shows less than "
         "the top); the other faces' rows say where it is."),
        ("suggestion", "Where to fly next",
         f"For each face not covered, where a camera would see it well: "
         f"{s.suggest_elevation_deg:g}° up on that side of the animal, or straight above it "
         "for the top. The side is the animal's own (ahead of its head, its left, behind it, "
         "its right), taken at the heading it had in the track's middle frame; with the "
         "gimbal yaw of the SRT it is also a compass bearing from the animal (degrees "
         "clockwise from north) and a height above the horizon."),
    ]

    def terms(items: list[tuple[str, str, str]]) -> str:
        return "<dl class=\"terms\">" + "".join(
            f'<dt id="term-{key}">{esc(name)}</dt><dd>{text}</dd>' for key, name, text in items
        ) + "</dl>"

    return "\n".join([
        f"<p>The numbers and thresholds below are the ones this run used: run "
        f"<code>{esc(str(run['run_id']))}</code>, recorded {esc(str(when))}, from the boxes "
        f"and face labels at log position {esc(str(run['as_of_position']))}. Change them "
        "with <code>wildlift viewpoints --set grades.NAME=VALUE</code> (and "
        "<code>--threshold</code>, <code>--grid</code>, <code>--exemplars</code>, "
        "<code>--min-separation</code>, <code>--area-reference</code>).</p>",
        "<h3>Each face in each frame</h3>", terms(per_frame),
        "<h3>Each track (one animal over the flight)</h3>", terms(per_track)])


def _link_to_terms() -> str:
    return ('<p class="caption">Grades, diversity and E are defined, with this run\'s '
            'thresholds, under <a href="#terms">How to read this report</a>.</p>')


def _suggestion_table(suggestions: list[dict[str, Any]], face_rows: list[dict[str, Any]],
                      grades: GradeSettings, classes: dict[int, str], *,
                      per_track: bool) -> str:
    best = {(r["track_id"], r["face"]): r["max_q"] for r in face_rows}
    order = {f: i for i, f in enumerate(VIEW_FACES)}
    rows = []
    for s in sorted(suggestions, key=lambda s: (s["track_id"], order.get(s["face"], 9))):
        max_q = best.get((s["track_id"], s["face"]))
        why = (f"never seen (best Q {_number(max_q)}, under {grades.never_seen_q:g})"
               if s["reason"] == "never_seen" else
               f"seen, never well (best Q {_number(max_q)}, under {grades.covered_q:g})")
        cells = [] if per_track else [(_track_link(s["track_id"]), True),
                                      classes.get(s["track_id"])]
        rows.append((*cells, s["face"], why, on_the_animal(s["azimuth_deg"],
                                                             s["elevation_deg"]),
                     by_compass(s["bearing_deg"], s["elevation_world_deg"]),
                     f"frame {s['frame']}"))
    header = ("face to capture", "why", "camera, on the animal", "camera, by the compass",
              "animal's heading at")
    return _table(header if per_track else ("track", "class", *header), rows,
                  cls="suggestions")


def _suggestions_html(suggestions: list[dict[str, Any]], face_rows: list[dict[str, Any]],
                      s: ViewpointSettings, classes: dict[int, str]) -> str:
    if not suggestions:
        return "<p>Every face of every track is covered: nothing left to capture.</p>"
    return "\n".join([
        f'<p class="caption">Each face not covered, and where to put the camera to see it '
        f'well: {s.suggest_elevation_deg:g}° up on that side of the animal (straight above '
        'for the top), in the animal\'s own directions and, when the telemetry gives the '
        'gimbal yaw, by the compass. An animal that turns takes its sides with it: the '
        'directions hold for the heading it had in the frame named. Details under '
        '<a href="#term-suggestion">Where to fly next</a>.</p>',
        _suggestion_table(suggestions, face_rows, s.grades, classes, per_track=False)])


# ----------------------------------------------------------------------------- the page


class _Section:
    """One section of the page: a heading, pictures (PNG inline, others linked), a
    caption, and HTML (already escaped) shown under the caption."""

    def __init__(self, heading: str, paths: Sequence[Path], caption: str, body_html: str = "",
                 *, anchor: str = "") -> None:
        self.heading, self.paths, self.caption = heading, list(paths), caption
        self.body_html, self.anchor = body_html, anchor


_INLINE = frozenset({".png", ".jpg", ".jpeg", ".gif", ".svg"})
_CSS = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}"
        "section{margin-bottom:2.5em}"
        "img{max-width:100%;height:auto;border:1px solid #ddd;margin:0.25em 0}"
        ".caption{color:#555}"
        "table{border-collapse:collapse;margin:0.5em 0}"
        "th,td{border:1px solid #ccc;padding:0.2em 0.6em;text-align:left}"
        "td.n{text-align:right;font-variant-numeric:tabular-nums}"
        "th{background:#f3f3f3}"
        "dl.terms dt{font-weight:bold;margin-top:0.6em}"
        "dl.terms dd{margin-left:1.5em}"
        "nav a{margin-right:0.8em}")


def _write_page(directory: Path, title: str, sections: list[_Section]) -> Path:
    """``directory/index.html``: self-contained (no external assets, no script), every
    text escaped, every picture referenced relative to ``directory``."""
    esc = html.escape
    base = directory.absolute()
    nav = " ".join(f'<a href="#{esc(s.anchor, quote=True)}">{esc(s.heading)}</a>'
                   for s in sections if s.anchor)
    body = [f"<nav>{nav}</nav>"] if nav else []
    for s in sections:
        anchor = f' id="{esc(s.anchor, quote=True)}"' if s.anchor else ""
        body.append(f"<section{anchor}>")
        body.append(f"<h2>{esc(s.heading)}</h2>")
        inline, links = [], []
        for p in map(Path, s.paths):
            href = esc(quote(Path(os.path.relpath(p.absolute(), base)).as_posix()), quote=True)
            if p.suffix.lower() in _INLINE:
                inline.append(f'<a href="{href}"><img src="{href}" alt="{esc(p.name)}"></a>')
            else:
                kind = esc(p.suffix.lstrip(".").upper() or "file")
                links.append(f'<a href="{href}">{esc(p.name)}</a> ({kind})')
        if inline:
            body.append('<div class="images">' + "\n".join(inline) + "</div>")
        if links:
            body.append('<p class="links">' + " &middot; ".join(links) + "</p>")
        if s.caption:
            body.append(f'<p class="caption">{esc(s.caption)}</p>')
        if s.body_html:
            body.append(s.body_html)
        body.append("</section>")
    page = "\n".join(["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
                      f"<title>{esc(title)}</title>", f"<style>{_CSS}</style>", "</head>",
                      "<body>", f"<h1>{esc(title)}</h1>", *body, "</body>", "</html>", ""])
    index = directory / "index.html"
    index.write_text(page, encoding="utf-8")
    return index


def _number(value: Any, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "n/a"
    if isinstance(value, float):
        return format(value, f".{digits}f")
    return str(value)


def _cell(value: Any) -> str:
    """A table cell: text (escaped; numbers right-aligned), or ``(html, True)`` for
    markup made here."""
    if isinstance(value, tuple):
        return f"<td>{value[0]}</td>"
    text = html.escape(_number(value))
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"<td>{text}</td>"
    return f'<td class="n">{text}</td>'


def _table(header: Sequence[str] | None, rows: Sequence[Sequence[Any]], *, cls: str) -> str:
    """An HTML table; without a header, each row's first cell is its heading."""
    esc = html.escape
    out = [f'<table class="{esc(cls, quote=True)}">']
    if header is not None:
        out.append("<tr>" + "".join(f"<th>{esc(h)}</th>" for h in header) + "</tr>")
    for row in rows:
        if header is None:
            first, *rest = row
            out.append(f'<tr><th scope="row">{esc(str(first))}</th>'
                       + "".join(map(_cell, rest)) + "</tr>")
        else:
            out.append("<tr>" + "".join(map(_cell, row)) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _tracking_summary(opened: Any, video_id: str) -> dict[str, Any]:
    """What the tracking stage made of the video, from the ``videos``, ``tracklets``,
    ``detections`` and ``boxes`` views."""
    video = opened.query("SELECT n_frames, n_sampled, fps, sample_fps, width, height FROM "
                         "videos WHERE video_id = ?", [video_id]).to_pylist()
    tracklets = opened.query("SELECT track_id, class, first_frame, last_frame, n_frames, "
                             "n_reidentified FROM tracklets WHERE video_id = ? ORDER BY "
                             "track_id", [video_id]).to_pylist()
    detections = opened.query(
        "SELECT count(*) AS total, count(*) FILTER (WHERE dropped IS NOT NULL) AS dropped, "
        "count(*) FILTER (WHERE track_id IS NOT NULL) AS tracked, "
        "count(DISTINCT frame) FILTER (WHERE track_id IS NOT NULL) AS frames_tracked "
        "FROM detections WHERE video_id = ?", [video_id]).to_pylist()[0]
    sources = opened.query("SELECT source, count(*) AS boxes FROM boxes WHERE video_id = ? "
                           "GROUP BY source ORDER BY source", [video_id]).to_pylist()
    return {"video": video[0] if video else {}, "tracklets": tracklets,
            "detections": detections, "sources": sources}


def _tracking_html(video_id: str, summary: dict[str, Any]) -> str:
    v, d, tracklets = summary["video"], summary["detections"], summary["tracklets"]
    reid = sum(t["n_reidentified"] or 0 for t in tracklets)
    n_boxes = sum(s["boxes"] for s in summary["sources"])
    facts = [
        ("video", video_id),
        ("frames", f"{_number(v.get('n_sampled'))} sampled of {_number(v.get('n_frames'))} "
                   f"({_number(v.get('width'))}x{_number(v.get('height'))}, "
                   f"{_number(v.get('sample_fps'), 1)} of {_number(v.get('fps'), 1)} fps)"),
        ("frames with a tracked animal", d["frames_tracked"]),
        ("tracks", len(tracklets)),
        ("reidentifications", f"{reid} (in {sum(bool(t['n_reidentified']) for t in tracklets)}"
                              " tracks)"),
        ("detections", f"{d['total']} ({d['tracked']} tracked, {d['dropped']} dropped)"),
        ("boxes", n_boxes),
    ]
    parts = [_table(None, facts, cls="facts"),
             "<h3>Boxes per source</h3>",
             _table(("source", "boxes"), [(s["source"], s["boxes"]) for s in summary["sources"]],
                    cls="sources"),
             "<h3>Tracks</h3>",
             _table(("track", "class", "first frame", "last frame", "frames",
                     "reidentified"),
                    [((_track_link(t["track_id"]), True), t["class"], t["first_frame"],
                      t["last_frame"], t["n_frames"], t["n_reidentified"])
                     for t in tracklets], cls="tracklets")]
    return "\n".join(parts)


def _track_link(track: int) -> str:
    return f'<a href="#track-{int(track)}">{int(track)}</a>'


def _occluder(track: int | None) -> Any:
    return "none" if track is None else (f"track {_track_link(track)}", True)


def _coverage_html(coverage: list[dict[str, Any]], classes: dict[int, str]) -> str:
    rows = []
    for c in coverage:
        rows.append(((_track_link(c["track_id"]), True), classes.get(c["track_id"]),
                     c["n_frames"], c["grade"], c["diversity"], f"{c['n_covered']} of 5",
                     ", ".join(c["covered"]) or "none", ", ".join(c["never_seen"]) or "none",
                     c["mean_e"], _occluder(c["primary_occluder"]),
                     "yes" if c["hard_to_photograph"] else "no"))
    return _table(("track", "class", "frames", "grade", "diversity", "faces covered",
                   "covered", "never seen", "mean E", "primary occluder",
                   "hard to photograph"), rows, cls="coverage")


def _face_table(rows: list[dict[str, Any]]) -> str:
    order = {f: i for i, f in enumerate(VIEW_FACES)}
    rows = sorted(rows, key=lambda r: order.get(r["face"], len(order)))
    return _table(("face", "coverage", "max Q", "mean E", "best frame", "worst frame",
                   "covered", "never seen", "consistently occluded"),
                  [(r["face"], r["coverage"], r["max_q"], r["mean_e"], r["best_frame"],
                    r["worst_frame"], "yes" if r["covered"] else "no",
                    "yes" if r["never_seen"] else "no",
                    "yes" if r["consistently_occluded"] else "no") for r in rows],
                  cls="faces")
