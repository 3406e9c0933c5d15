"""CVAT for video 1.1: the 2D tracks (mask boxes) as the XML CVAT imports into a task made
from the whole video, and kabr-tools' readers (``tracks_extractor``, ``cvat2ultralytics``)
read.

``export_cvat`` writes ``<video_id>.xml`` per video (docs/architecture.md §9):

- ``<meta><task>`` as CVAT writes it for a video task: ``name`` (the video id), ``size``
  (the video file's frame count), ``mode`` ``interpolation``, ``overlap`` 0,
  ``start_frame`` 0, ``stop_frame`` size - 1, an empty ``frame_filter``, the ``labels``
  (each species, ``rectangle``, with the ``manual`` attribute below), ``original_size``
  (the video's width and height) and ``source`` (the video's file name). No dates, so the
  same store gives the same bytes.
- one ``<track id label source>`` per exported track, ``id`` our track id (after merges
  and splits, as the ``boxes`` view has it), ``label`` its species.
- Frames are the **video's frame numbers** (each sampled frame's ``source_frame``, the
  ``frames`` view), not our sampled frame indices: a CVAT task made from the video
  numbers its frames so, and kabr-tools indexes the decoded video by them.
- Every measured mask box (``VideoExport.bbox2d``; x1, y1, x2, y2 in pixels, ends
  exclusive, written as ``xtl ytl xbr ybr`` with "%.2f") is a ``keyframe="1"`` box: CVAT
  keeps only keyframes of a track on import and interpolates between them. Boxes without
  a mask are left out.
- Where a track is missing from the next sampled frame (a gap, or its end), an
  ``outside="1"`` keyframe box at that frame repeats the last box, as CVAT itself writes a
  shape's end. A track seen on the last sampled frame has no closing box (it lasts to the
  end of the task, as CVAT's own writer does for a shape on the last frame). kabr-tools'
  readers do not skip outside boxes: they read that box as one more frame of the track.
- ``occluded="0"`` and ``z_order="0"`` on every box.

Which boxes a person set ("keyframe flags from the edits"): every box is a keyframe for
CVAT's sake, so the keyframe flag cannot say it. It goes in two places:

- a box ``<attribute name="manual">true</attribute>`` (``false`` otherwise), declared in
  each label of ``<meta>`` as a mutable ``checkbox`` attribute with default ``false``.
  CVAT imports an attribute by name when the task's label declares it (create the task
  with these labels, or from this file's meta) and drops it otherwise, so the file imports
  either way. A box is manual when its source is one a person sets
  (`exporters.source.REVIEWED_SOURCES`: edited, snapped, proportions, copied, propagated);
  the closing outside boxes carry ``false``.
- the track's ``source``: ``manual`` when any of its boxes is, else ``auto`` (CVAT's own
  values). CVAT's importer ignores it (it marks every imported track ``file``); readers
  of the file see it.

CVAT publishes no XSD for this format; the tests check the structure against a small one
of their own (tests/data/cvat_video_1_1.xsd) and against re-implementations of CVAT's and
kabr-tools' readers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from exporters.source import (
    REVIEWED_SOURCES,
    ExportResult,
    ExportSet,
    VideoExport,
    inside,
    prepare_out_dir,
)
from wildlift.interchange.cvat import MANUAL_ATTRIBUTE


@dataclass(frozen=True)
class CvatBox:
    """One ``<box>`` of a track."""

    frame: int
    """The video's frame number."""
    xtl: float
    ytl: float
    xbr: float
    ybr: float
    outside: bool = False
    manual: bool = False


@dataclass(frozen=True)
class CvatTrack:
    track_id: int
    label: str
    source: str
    """``manual`` or ``auto``."""
    boxes: list[CvatBox]


@dataclass(frozen=True)
class CvatTask:
    """What ``<meta><task>`` says."""

    name: str
    size: int
    width: int
    height: int
    source: str
    labels: list[str]


def _f(value: float) -> str:
    text = f"{value:.2f}"
    return "0.00" if text == "-0.00" else text


def video_tracks(video: VideoExport) -> tuple[CvatTask, list[CvatTrack]]:
    """The task and tracks of one video's export, by the module's rules."""
    sampled = sorted(video.source_frames)
    following = {f: sampled[i + 1] for i, f in enumerate(sampled[:-1])}
    tracks = []
    for track in sorted({int(t) for t in video.track_ids}):
        rows = [i for i in np.nonzero(video.track_ids == track)[0]
                if all(math.isfinite(float(v)) for v in video.bbox2d[i])]
        rows.sort(key=lambda i: int(video.frames[i]))
        if not rows:
            continue
        seen = {int(video.frames[i]) for i in rows}
        boxes = []
        for i in rows:
            frame = int(video.frames[i])
            x1, y1, x2, y2 = (float(v) for v in video.bbox2d[i])
            manual = video.sources[i] in REVIEWED_SOURCES
            boxes.append(CvatBox(video.source_frames[frame], x1, y1, x2, y2, manual=manual))
            after = following.get(frame)
            if after is not None and after not in seen:
                boxes.append(CvatBox(video.source_frames[after], x1, y1, x2, y2, outside=True))
        label = video.classes[rows[0]]
        source = "manual" if any(b.manual for b in boxes) else "auto"
        tracks.append(CvatTrack(track, label, source, boxes))
    size = video.n_frames or (max(video.source_frames.values()) + 1 if video.source_frames
                              else 0)
    labels = sorted({t.label for t in tracks})
    return CvatTask(video.video_id, size, video.width, video.height, video.path.name,
                    labels), tracks


def cvat_document(task: CvatTask, tracks: list[CvatTrack]) -> str:
    """The CVAT for video 1.1 XML of ``tracks`` (two-space indents, ``\\n`` line ends)."""
    lines = ['<?xml version="1.0" encoding="utf-8"?>', "<annotations>",
             "  <version>1.1</version>", "  <meta>", "    <task>"]

    def element(depth: int, name: str, text: str | int) -> None:
        lines.append(f"{'  ' * depth}<{name}>{escape(str(text))}</{name}>")

    for name, value in (("name", task.name), ("size", task.size), ("mode", "interpolation"),
                        ("overlap", 0), ("start_frame", 0),
                        ("stop_frame", max(task.size - 1, 0))):
        element(3, name, value)
    lines.append("      <frame_filter></frame_filter>")
    lines.append("      <labels>")
    for label in task.labels:
        lines += ["        <label>"]
        element(5, "name", label)
        element(5, "type", "rectangle")
        lines += ["          <attributes>", "            <attribute>"]
        for name, value in (("name", MANUAL_ATTRIBUTE), ("mutable", "True"),
                            ("input_type", "checkbox"), ("default_value", "false"),
                            ("values", "false")):
            element(7, name, value)
        lines += ["            </attribute>", "          </attributes>", "        </label>"]
    lines.append("      </labels>")
    lines.append("      <original_size>")
    element(4, "width", task.width)
    element(4, "height", task.height)
    lines.append("      </original_size>")
    element(3, "source", task.source)
    lines += ["    </task>", "  </meta>"]
    for track in tracks:
        lines.append(f"  <track id=\"{track.track_id}\" label={quoteattr(track.label)} "
                     f"source={quoteattr(track.source)}>")
        for b in track.boxes:
            lines.append(
                f"    <box frame=\"{b.frame}\" outside=\"{int(b.outside)}\" occluded=\"0\" "
                f"keyframe=\"1\" xtl=\"{_f(b.xtl)}\" ytl=\"{_f(b.ytl)}\" xbr=\"{_f(b.xbr)}\" "
                f"ybr=\"{_f(b.ybr)}\" z_order=\"0\">")
            lines.append(f"      <attribute name=\"{MANUAL_ATTRIBUTE}\">"
                         f"{'true' if b.manual else 'false'}</attribute>")
            lines.append("    </box>")
        lines.append("  </track>")
    lines.append("</annotations>")
    return "".join(f"{line}\n" for line in lines)


def export_cvat(data: ExportSet, out_dir: Path) -> ExportResult:
    """``<video_id>.xml`` (CVAT for video 1.1) per video in ``out_dir`` (new or empty);
    ``n_boxes`` counts the measured boxes written (not the closing outside boxes)."""
    out = prepare_out_dir(out_dir)
    n = 0
    for video in data.videos:
        task, tracks = video_tracks(video)
        n += sum(1 for t in tracks for b in t.boxes if not b.outside)
        inside(out, f"{video.video_id}.xml").write_text(cvat_document(task, tracks),
                                                         encoding="utf-8", newline="")
    return ExportResult.of(out, n, len(data.videos))
