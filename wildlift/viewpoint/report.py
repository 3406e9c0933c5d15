"""The pictures of a viewpoint run, from its views: per track a filmstrip, a quality
heatmap, the unfolded box and a coverage pie; per video the occlusion heatmap; an index.

Exemplar crops come from the video itself, cut around the box's projection.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wildlift.errors import InputError
from wildlift.geometry import project
from wildlift.rt.service import load_video
from wildlift.rt.video import read_frames
from wildlift.service import open_for_reading
from wildlift.viewpoint import plots
from wildlift.viewpoint.service import Scene, load_scene
from wildlift.viewpoint.visibility import VIEW_FACES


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


def write_report(store_path: Path, video_id: str, directory: Path) -> Path:
    """Draw the pictures of the video's latest viewpoint run into ``directory`` and
    return its index.html."""
    with open_for_reading(store_path) as opened:
        coverage = opened.query("SELECT * FROM coverage WHERE video_id = ? ORDER BY track_id",
                                [video_id]).to_pylist()
        faces = opened.query("SELECT track_id, frame, face, q, visible, occlusion_pct "
                             "FROM face_visibility WHERE video_id = ? ORDER BY track_id, "
                             "frame", [video_id]).to_pylist()
        exemplars = opened.query("SELECT track_id, face, rank, frame, q FROM exemplars WHERE "
                                 "video_id = ? ORDER BY track_id, face, rank",
                                 [video_id]).to_pylist()
        per_frame = opened.query("SELECT track_id, frame, dominant_face, occlusion_pct FROM "
                                 "frame_viewpoints WHERE video_id = ? ORDER BY track_id, "
                                 "frame", [video_id]).to_pylist()
    if not coverage:
        raise InputError(f"video {video_id!r} has no viewpoint run; run `wildlift "
                         "viewpoints` first")
    scene = load_scene(store_path, video_id)
    row_of = {(int(f), int(t)): i for i, (f, t) in enumerate(zip(scene.frames,
                                                                  scene.track_ids, strict=True))}
    record = load_video(store_path, video_id)
    wanted = {e["frame"] for e in exemplars}
    crops: dict[tuple[int, int], np.ndarray] = {}
    by_frame: dict[int, list[int]] = {}
    for e in exemplars:
        by_frame.setdefault(e["frame"], []).append(e["track_id"])
    for vf in read_frames(record.path, [f for f in record.frames if f.frame in wanted]):
        for track in by_frame[vf.frame]:
            row = row_of.get((vf.frame, track))
            if row is not None:
                crops[(vf.frame, track)] = _crop(scene, row, vf.rgb)

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    sections = []
    frames_all = sorted({r["frame"] for r in faces})
    col = {f: i for i, f in enumerate(frames_all)}
    tracks = [c["track_id"] for c in coverage]
    occlusion = np.full((len(tracks), len(frames_all)), np.nan)
    for r in per_frame:
        if r["occlusion_pct"] is not None:
            occlusion[tracks.index(r["track_id"]), col[r["frame"]]] = r["occlusion_pct"]
    for c in coverage:
        track = c["track_id"]
        mine = [r for r in faces if r["track_id"] == track]
        frames = np.array(sorted({r["frame"] for r in mine}))
        index = {f: i for i, f in enumerate(frames)}
        q = np.full((len(frames), 5), np.nan)
        for r in mine:
            if r["visible"]:
                q[index[r["frame"]], VIEW_FACES.index(r["face"])] = r["q"]
        agg = np.array([np.nanmax(q[:, f]) if np.any(np.isfinite(q[:, f])) else np.nan
                        for f in range(5)])
        agg[[f in c["never_seen"] for f in VIEW_FACES]] = np.nan
        ex = {f: [(e["frame"], e["q"], crops[(e["frame"], track)]) for e in exemplars
                  if e["track_id"] == track and e["face"] == f
                  and (e["frame"], track) in crops] for f in VIEW_FACES}
        dominant = {r["frame"]: r["dominant_face"] for r in per_frame if r["track_id"] == track}
        timeline = np.array([VIEW_FACES.index(dominant[f]) if dominant.get(f) else -1
                             for f in frames])
        name = f"track-{track}"
        title = (f"{video_id} track {track}: grade {c['grade']}, diversity "
                 f"{c['diversity']:.2f}")
        paths = [
            *plots.filmstrip(directory / f"{name}-filmstrip", title=title, faces=VIEW_FACES,
                             exemplars=ex, timeline_frames=frames, timeline_dominant=timeline,
                             missing=list(c["never_seen"])),
            *plots.quality_heatmap(directory / f"{name}-quality", title=title,
                                   faces=VIEW_FACES, frames=frames, quality=q),
            *plots.unfolded_box(directory / f"{name}-box", title=title, faces=VIEW_FACES,
                                quality=agg),
            *plots.coverage_pie(directory / f"{name}-coverage", title=title, faces=VIEW_FACES,
                                coverage=np.array([c[f"c_{f}"] for f in VIEW_FACES])),
        ]
        never = ", ".join(c["never_seen"]) or "none"
        sections.append((f"Track {track}", paths,
                         f"grade {c['grade']} ({c['n_covered']} of 5 faces covered), "
                         f"never seen: {never}, mean effective visibility "
                         f"{'n/a' if c['mean_e'] is None else format(c['mean_e'], '.2f')}"
                         f"{', hard to photograph' if c['hard_to_photograph'] else ''}"))
    occ_paths = plots.occlusion_heatmap(directory / "occlusion", title=f"{video_id}: occlusion",
                                        track_labels=[f"track {t}" for t in tracks],
                                        frames=np.array(frames_all), occlusion=occlusion)
    sections.insert(0, ("Occlusion by other animals", occ_paths,
                        "share of each animal's visible faces hidden by other animals' boxes"))
    return plots.write_index(directory, title=f"WildLIFT-V: {video_id}", sections=sections)
