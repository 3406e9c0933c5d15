"""The pictures of a viewpoint run, from its views: per track a filmstrip, a quality
heatmap, the unfolded box and a coverage pie; per video the occlusion heatmap; one
self-contained index.html (no server, no script, relative links) with the tracking and
coverage summaries at the top and a per-face table beside each track's pictures.

Exemplar crops come from the video itself, cut around the box's projection.
"""

from __future__ import annotations

import html
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any
from urllib.parse import quote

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
        summary = _tracking_summary(opened, video_id)
        face_rows = opened.query("SELECT * FROM face_summary WHERE video_id = ? ORDER BY "
                                 "track_id", [video_id]).to_pylist()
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
    sections: list[_Section] = []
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
        sections.append(_Section(
            f"Track {track}", paths,
            f"grade {c['grade']} ({c['n_covered']} of 5 faces covered), never seen: {never}, "
            f"mean effective visibility {_number(c['mean_e'])}"
            f"{', hard to photograph' if c['hard_to_photograph'] else ''}",
            _face_table([r for r in face_rows if r["track_id"] == track]), anchor=name))
    occ_paths = plots.occlusion_heatmap(directory / "occlusion", title=f"{video_id}: occlusion",
                                        track_labels=[f"track {t}" for t in tracks],
                                        frames=np.array(frames_all), occlusion=occlusion)
    sections.insert(0, _Section("Occlusion by other animals", occ_paths,
                                "share of each animal's visible faces hidden by other "
                                "animals' boxes", anchor="occlusion"))
    classes = {t["track_id"]: t["class"] for t in summary["tracklets"]}
    top = [_Section("Tracking summary", [], "", _tracking_html(video_id, summary),
                    anchor="tracking"),
           _Section("Coverage per track", [], "grade A/B/C/F by the number of faces covered, "
                    "never seen: faces no frame showed well enough (the thresholds are in "
                    "viewpoint_runs.settings); mean E: effective visibility V (1 - O/100) "
                    "over the visible faces",
                    _coverage_html(coverage, classes), anchor="coverage")]
    return _write_page(directory, f"WildLIFT-V: {video_id}", [*top, *sections])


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
