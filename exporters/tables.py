"""Plain-text exports of the boxes: CSV trajectories (and per-track coverage) for
spreadsheets and R, and MOTChallenge text of the 2D tracks for TrackEval and MOT tools.

``export_csv`` writes ``trajectories.csv``, one row per exported box (video, track, frame;
rejected boxes are never exported), sorted by video_id, track_id, frame:

- video_id, track_id, class, frame (sampled frame index), t (seconds, the frame's camera
  time from the video's start);
- cx, cy, cz: the box centre in the reconstruction's world (reconstruction units); l, w, h
  along the animal's front, left and up (the semantic box, by ``face_labels``);
- heading_x, heading_y, heading_z: the unit heading, the box's local x axis in the world;
- speed: units per second, the centre's central difference over the track's neighbouring
  exported rows, |c[i+1] - c[i-1]| / (t[i+1] - t[i-1]), one-sided at a track's first and
  last row, blank for a track of one row;
- source, reviewed: as in the ``boxes`` view (reviewed blank when nobody reviewed it);
- with ``metres_per_unit`` (see ``exporters.source.metres_per_unit``): cx_m, cy_m, cz_m,
  l_m, w_m, h_m, speed_m_s, the same values times the video's metres per unit; blank for a
  video without a scale.

With ``coverage_store``, ``coverage.csv`` holds the store's ``coverage`` view for the
exported tracks (video_id, track_id, c_front ... c_top, diversity, n_covered, grade,
never_seen as ';'-joined faces, mean_e, hard_to_photograph as true/false,
primary_occluder).

Both are comma-separated with a header line (Python's ``csv`` module, ``\\n`` line ends);
floats are fixed-point with 6 decimals, missing values are empty cells.

``export_mot`` writes, per video, ``<video_id>.txt``: MOTChallenge tracker rows
``frame,id,x,y,w,h,conf,-1,-1,-1`` of each exported box that has a mask, where frame is the
sampled frame index + 1 (MOTChallenge frames are 1-based), (x, y) the mask box's top-left
corner and (w, h) its size in pixels, conf the detection's score (1 without one); rows by
frame, then id. ``seqinfo/<video_id>.ini`` gives the sequence: name, imDir, frameRate (the
sampling rate), seqLength (the sampled frames up to the last reconstructed one), imWidth,
imHeight, imExt. For TrackEval, the ``.txt`` files are a tracker's ``data`` folder and each
``.ini`` is a sequence's ``seqinfo.ini``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from exporters.source import ExportResult, ExportSet, VideoExport, inside, prepare_out_dir
from wildlift.session import as_session

TRAJECTORY_COLUMNS = ("video_id", "track_id", "class", "frame", "t", "cx", "cy", "cz", "l",
                      "w", "h", "heading_x", "heading_y", "heading_z", "speed", "source",
                      "reviewed")
METRE_COLUMNS = ("cx_m", "cy_m", "cz_m", "l_m", "w_m", "h_m", "speed_m_s")
COVERAGE_COLUMNS = ("video_id", "track_id", "c_front", "c_back", "c_left", "c_right", "c_top",
                    "diversity", "n_covered", "grade", "never_seen", "mean_e",
                    "hard_to_photograph", "primary_occluder")
TRAJECTORIES = "trajectories.csv"
COVERAGE = "coverage.csv"
MOT_EXT = ".jpg"


def _float(value: float | None) -> str:
    """Fixed 6 decimals; empty for None or NaN; never "-0.000000"."""
    if value is None or not math.isfinite(value):
        return ""
    text = f"{value:.6f}"
    return "0.000000" if text == "-0.000000" else text


def _number(value: float) -> str:
    """The shortest of the fixed 6 decimals: 161 for 161.0, 0.946832 for a score."""
    text = f"{value:.6f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def _write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> int:
    n = 0
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        for row in rows:
            writer.writerow(row)
            n += 1
    return n


def track_speeds(frames: np.ndarray, track_ids: np.ndarray, centers: np.ndarray,
                 times: np.ndarray) -> np.ndarray:
    """(N,) speed of each row (units per time unit): the centre's central difference over
    the neighbouring rows of the same track in frame order, one-sided at a track's ends,
    NaN for a track of one row (or where the neighbours share a time)."""
    speed = np.full(len(frames), np.nan)
    for track in np.unique(track_ids):
        rows = np.nonzero(track_ids == track)[0]
        rows = rows[np.argsort(frames[rows], kind="stable")]
        if len(rows) < 2:
            continue
        for k, i in enumerate(rows):
            before, after = rows[max(k - 1, 0)], rows[min(k + 1, len(rows) - 1)]
            dt = times[after] - times[before]
            if dt > 0:
                speed[i] = float(np.linalg.norm(centers[after] - centers[before])) / dt
    return speed


def _trajectory_rows(video: VideoExport, scale: float | None, metres: bool
                     ) -> list[tuple[tuple[int, int], list[str]]]:
    n = len(video.frames)
    times = np.array([video.cameras[int(f)].t for f in video.frames], dtype=float)
    centers, dims = video.boxes.center, video.boxes.dims
    heading = video.boxes.rotation[:, :, 0] if n else np.zeros((0, 3))
    speed = track_speeds(video.frames, video.track_ids, centers, times)
    out = []
    for i in range(n):
        row = [video.video_id, str(int(video.track_ids[i])), video.classes[i],
               str(int(video.frames[i])), _float(times[i]),
               *(_float(x) for x in centers[i]), *(_float(x) for x in dims[i]),
               *(_float(x) for x in heading[i]), _float(speed[i]), video.sources[i] or "",
               video.reviewed[i] or ""]
        if metres:
            if scale is None:
                row += [""] * len(METRE_COLUMNS)
            else:
                row += [*(_float(x * scale) for x in centers[i]),
                        *(_float(x * scale) for x in dims[i]), _float(speed[i] * scale)]
        out.append(((int(video.track_ids[i]), int(video.frames[i])), row))
    return out


def export_csv(data: ExportSet, out_dir: Path, *, metres_per_unit: dict[str, float] | None = None,
               coverage_store: Path | None = None) -> ExportResult:
    """``trajectories.csv`` (and ``coverage.csv`` from ``coverage_store``'s ``coverage``
    view) in ``out_dir`` (new or empty); see the module's docstring for the columns."""
    out = prepare_out_dir(out_dir)
    metres = bool(metres_per_unit)
    scales = metres_per_unit or {}
    header = TRAJECTORY_COLUMNS + (METRE_COLUMNS if metres else ())
    rows: list[list[str]] = []
    for video in sorted(data.videos, key=lambda v: v.video_id):
        keyed = _trajectory_rows(video, scales.get(video.video_id), metres)
        rows += [row for _, row in sorted(keyed, key=lambda kr: kr[0])]
    _write_csv(out / TRAJECTORIES, header, rows)
    if coverage_store is not None:
        tracks = {(v.video_id, int(t)) for v in data.videos for t in np.unique(v.track_ids)}
        _write_csv(out / COVERAGE, COVERAGE_COLUMNS, _coverage_rows(coverage_store, tracks))
    return ExportResult.of(out, len(rows), len(data.videos))


def _coverage_rows(store_path: Path, tracks: set[tuple[str, int]]) -> list[list[str]]:
    videos = sorted({v for v, _ in tracks})
    if not videos:
        return []
    columns = ", ".join(f'"{c}"' for c in COVERAGE_COLUMNS)
    with as_session(store_path).reading() as opened:
        found = opened.query(
            f"SELECT {columns} FROM coverage WHERE video_id IN "
            f"({', '.join('?' * len(videos))}) ORDER BY video_id, track_id",
            videos).to_pylist()
    out = []
    for r in found:
        if (r["video_id"], r["track_id"]) not in tracks:
            continue
        row = []
        for c in COVERAGE_COLUMNS:
            value = r[c]
            if value is None:
                row.append("")
            elif c == "never_seen":
                row.append(";".join(value))
            elif isinstance(value, bool):
                row.append("true" if value else "false")
            elif isinstance(value, float):
                row.append(_float(value))
            else:
                row.append(str(value))
        out.append(row)
    return out


def sequence_length(video: VideoExport) -> int:
    """Sampled frames up to the last one with a camera (MOTChallenge ``seqLength``)."""
    return max(video.cameras) + 1 if video.cameras else 0


def frame_rate(video: VideoExport) -> float:
    """The sampling rate: the video's rate over the median step between sampled frames."""
    source = np.array(sorted(c.source_frame for c in video.cameras.values()), dtype=float)
    steps = np.diff(source)
    steps = steps[steps > 0]
    return float(video.fps / np.median(steps)) if len(steps) else float(video.fps)


def _seqinfo(video: VideoExport) -> str:
    return "\n".join([
        "[Sequence]", f"name={video.video_id}", "imDir=img1",
        f"frameRate={_number(frame_rate(video))}", f"seqLength={sequence_length(video)}",
        f"imWidth={video.width}", f"imHeight={video.height}", f"imExt={MOT_EXT}", ""])


def mot_rows(video: VideoExport) -> list[str]:
    """The video's MOTChallenge tracker lines, by frame then id (boxes without a mask are
    left out)."""
    keyed = []
    for i in range(len(video.frames)):
        x1, y1, x2, y2 = (float(v) for v in video.bbox2d[i])
        if not all(math.isfinite(v) for v in (x1, y1, x2, y2)):
            continue
        score = float(video.scores[i])
        conf = score if math.isfinite(score) else 1.0
        frame, ident = int(video.frames[i]) + 1, int(video.track_ids[i])
        line = ",".join([str(frame), str(ident), _number(x1), _number(y1), _number(x2 - x1),
                         _number(y2 - y1), _number(conf), "-1", "-1", "-1"])
        keyed.append(((frame, ident), line))
    return [line for _, line in sorted(keyed, key=lambda kl: kl[0])]


def export_mot(data: ExportSet, out_dir: Path) -> ExportResult:
    """MOTChallenge tracker files (``<video_id>.txt``) and ``seqinfo/<video_id>.ini`` per
    video in ``out_dir`` (new or empty); ``n_boxes`` counts the rows written."""
    out = prepare_out_dir(out_dir)
    (out / "seqinfo").mkdir()
    n = 0
    for video in data.videos:
        lines = mot_rows(video)
        n += len(lines)
        inside(out, f"{video.video_id}.txt").write_text("".join(f"{x}\n" for x in lines),
                                                         newline="")
        inside(out, f"seqinfo/{video.video_id}.ini").write_text(_seqinfo(video), newline="")
    return ExportResult.of(out, n, len(data.videos))
