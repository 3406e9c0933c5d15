"""Wildbook bulk import: each animal (track) as an encounter with its exemplar crops per
viewpoint, and the bilateral completeness of every animal.

Layout under ``out_dir``::

    wildbook_import.csv     Wildbook's bulk-import sheet, one row (encounter) per track
    media/<video>_t<track>_<face>_f<frame>.jpg   the crops the sheet names
    media.csv               every crop: its track, frame, face, Wildbook viewpoint, Q, E,
                            occlusion and grade
    bilateral.csv           per track: its left and right flank's best grade and frame,
                            complete or which side is missing, and where to fly for it

The sheet's columns are those of Wildbook's bulk importer as of WildMeOrg/Wildbook 10.9.5
(``src/main/java/org/ecocean/api/bulk/BulkValidator.java`` for the field names,
``BulkImporter.java`` for what each does; the importer reads CSV or XLSX, the first
sheet):

- ``Encounter.genus``, ``Encounter.specificEpithet``: the track's species as a binomial
  (``--taxon SPECIES="Genus epithet"``; `DEFAULT_TAXA` otherwise). Wildbook checks the
  pair against its site's taxonomy, and requires both.
- ``Encounter.year`` ... ``Encounter.minutes``: the telemetry clock (local time) of the
  track's first exported frame. Wildbook requires the year; a video without a clock needs
  ``--date``.
- ``Encounter.decimalLatitude``, ``Encounter.decimalLongitude``: the animal's ground
  position at that frame where the map can place it (`exporters.gis.place_boxes`), else the
  drone's GPS position, else empty.
- ``Encounter.locationID``: ``--location-id`` (it must be one of the site's locations;
  Wildbook's upload page asks for it).
- ``Sighting.sightingID``: the video id, so a video's animals form one sighting.
- ``Encounter.researcherComments``: the WildLIFT video and track, and the bilateral
  completeness line.
- per crop N: ``Encounter.mediaAssetN`` (the file name, matched against the uploaded
  files), ``Encounter.mediaAssetN.keywords`` (Wildbook splits it on "_": the crop's
  Wildbook viewpoint, ``flank-left``/``flank-right``/``face-front``/..., and
  ``grade-A``...) and ``Encounter.qualityN`` (the exemplar's Q, the annotation's quality).

Wildbook 10.9.5's importer makes one whole-image annotation per media asset and sets no
viewpoint or box from the sheet, which is why the crops are tight around the animal and
the viewpoint travels as a keyword (and in ``media.csv``).

Exemplars are the ``exemplars`` view's (the best frames of each face by Q, apart in time),
the first ``per_face`` of each face among the exported boxes; a frame that is an exemplar
of several faces is one crop, under the face it shows best. A crop is the mask's box with
a margin (the projected box where there is no mask). Output is deterministic.
"""

from __future__ import annotations

import csv
import datetime as dt
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from exporters.gis import place_boxes, telemetry_of, unplaceable
from exporters.source import ExportSet, VideoExport, image_extent, inside, prepare_out_dir
from wildlift.errors import ExportError, InputError, shown
from wildlift.geometry import invert_pose, transform_points
from wildlift.rt.video import SampledFrame, read_frames
from wildlift.session import Session, SessionLike, as_session
from wildlift.viewpoint.bilateral import Bilateral, bilateral
from wildlift.viewpoint.report import place_exemplars

SHEET = "wildbook_import.csv"
MEDIA = "media.csv"
BILATERAL = "bilateral.csv"
WILDBOOK_VERSION = "10.9.5"
DEFAULT_TAXA = {
    "zebra": ("Equus", "quagga"),
    "plains zebra": ("Equus", "quagga"),
    "grevy's zebra": ("Equus", "grevyi"),
    "giraffe": ("Giraffa", "camelopardalis"),
    "elephant": ("Loxodonta", "africana"),
    "rhino": ("Ceratotherium", "simum"),
    "white rhino": ("Ceratotherium", "simum"),
    "black rhino": ("Diceros", "bicornis"),
}
"""Common names to binomials where ``--taxon`` does not say (plains zebra, the Masai-or-
reticulated giraffe's species as Wildbook's Giraffe sites list it, the savanna elephant,
the white rhino): a guess the CLI prints, so a Grevy's survey passes ``--taxon``."""
KEYWORD_FACE = {"left": "flank-left", "right": "flank-right", "front": "face-front",
                "back": "face-back", "top": "face-top"}
MARGIN = 0.15
JPEG_QUALITY = 95
_BINOMIAL = re.compile(r"^([A-Z][a-z]+) ([a-z][a-z-]+)$")
_FIXED = ("Encounter.genus", "Encounter.specificEpithet", "Encounter.year",
          "Encounter.month", "Encounter.day", "Encounter.hour", "Encounter.minutes",
          "Encounter.decimalLatitude", "Encounter.decimalLongitude", "Encounter.locationID",
          "Sighting.sightingID", "Encounter.researcherComments")
MEDIA_COLUMNS = ("file", "video_id", "track_id", "frame", "source_frame", "face", "rank",
                 "viewpoint", "q", "e", "occlusion_pct", "grade", "x1", "y1", "x2", "y2")
BILATERAL_COLUMNS = ("video_id", "track_id", "species", "complete", "missing", "left_grade",
                     "left_frame", "right_grade", "right_frame", "left_suggestion",
                     "right_suggestion")


@dataclass(frozen=True)
class WildbookResult:
    out_dir: Path
    files: list[Path]
    n_encounters: int
    n_without_exemplars: int
    """Exported tracks left out of the sheet: none of their exported frames is an
    exemplar (they are in ``bilateral.csv``)."""
    n_media: int
    bilateral: list[Bilateral]
    taxa: dict[str, tuple[str, str]]
    """Each exported species and the binomial it was written as."""
    positions: dict[str, str]
    """Video id -> where its encounters' positions come from: ``animal``, ``drone`` or
    ``none``."""

    @property
    def n_bytes(self) -> int:
        return sum(f.stat().st_size for f in self.files)


def parse_taxa(values: Sequence[str]) -> dict[str, tuple[str, str]]:
    """``SPECIES=Genus epithet`` pairs (``--taxon``), checked: a refusal names the bad one."""
    taxa = {}
    for value in values:
        name, _, binomial = value.partition("=")
        match = _BINOMIAL.match(binomial.strip())
        if not name.strip() or not match:
            raise InputError(f"--taxon {shown(value)}: expected SPECIES=\"Genus epithet\", e.g. "
                             "zebra=\"Equus grevyi\"")
        taxa[name.strip()] = (match[1], match[2])
    return taxa


def parse_date(value: str | None) -> dt.datetime | None:
    """``--date`` (ISO: 2024-01-31 or 2024-01-31T14:05), checked."""
    if value is None:
        return None
    try:
        return dt.datetime.fromisoformat(value)
    except ValueError:
        raise InputError(f"--date {shown(value)}: expected a date like 2024-01-31 or "
                         "2024-01-31T14:05") from None


def export_wildbook(data: ExportSet, out_dir: Path, store: SessionLike, *,
                    per_face: int = 1, taxa: Mapping[str, tuple[str, str]] | None = None,
                    location_id: str | None = None, date: dt.datetime | None = None
                    ) -> WildbookResult:
    """Write ``data``'s tracks (an `ExportSet` in reconstruction units) as a Wildbook bulk
    import under ``out_dir``; ``store`` gives the exemplars, viewpoints and telemetry.
    Everything is checked before the first file is written."""
    if per_face < 1:
        raise InputError(f"--per-face {per_face}: must be at least 1")
    session = as_session(store)
    selected = {(v.video_id, int(t)): set() for v in data.videos for t in v.track_ids}
    for v in data.videos:
        for t, f in zip(v.track_ids.tolist(), v.frames.tolist(), strict=True):
            selected[v.video_id, t].add(f)
    with session.reading():
        plans = [_plan(session, v, per_face, date) for v in data.videos]
        flanks = {(b.video_id, b.track_id): b for b in bilateral(
            session, [v.video_id for v in data.videos], frames=selected)}
    species = sorted({c for v in data.videos for c in v.classes})
    chosen = _taxa(species, taxa or {})
    if not any(p.encounters for p in plans):
        runs = session.rows("SELECT DISTINCT video_id FROM viewpoint_runs")
        why = ("no exported frame is an exemplar of its track (no face was seen well "
               "enough)" if runs else "no viewpoint run: run `wildlift viewpoints` first")
        raise ExportError(f"nothing to export: {why}; nothing was written")

    for plan in plans:
        if plan.encounters and not plan.video.path.is_file():
            raise InputError(f"{plan.video.path}: the video of {plan.video.video_id!r}, whose "
                             "frames the crops come from, has moved; nothing was written")
    out = prepare_out_dir(out_dir)
    (out / "media").mkdir()
    n_media = max((len(e.crops) for p in plans for e in p.encounters), default=0)
    header = list(_FIXED)
    for i in range(n_media):
        header += [f"Encounter.mediaAsset{i}", f"Encounter.mediaAsset{i}.keywords",
                   f"Encounter.quality{i}"]
    sheet, media, written = [], [], 0
    for plan in plans:
        images = _write_crops(out, plan)
        written += len(images)
        for enc in plan.encounters:
            genus, epithet = chosen[enc.species]
            b = flanks.get((plan.video.video_id, enc.track_id))
            row = [genus, epithet, enc.time.year, enc.time.month, enc.time.day,
                   enc.time.hour, enc.time.minute, _float(enc.lat, 7), _float(enc.lon, 7),
                   location_id or "", plan.video.video_id,
                   f"WildLIFT video {plan.video.video_id} track {enc.track_id}"
                   + (f"; bilateral: {b.line()}" if b else "")]
            for crop in enc.crops:
                row += [crop.file, "_".join(crop.keywords), _float(crop.q, 4)]
                media.append([crop.file, plan.video.video_id, enc.track_id, crop.frame,
                              crop.source_frame, crop.face, crop.rank, crop.viewpoint or "",
                              _float(crop.q, 4), _float(crop.e, 4),
                              _float(crop.occlusion_pct, 2), crop.grade or "",
                              *crop.box])
            sheet.append(row + [""] * (len(header) - len(row)))
    _write_csv(out / SHEET, header, sheet)
    _write_csv(out / MEDIA, MEDIA_COLUMNS, media)
    rows = [flanks[k] for k in sorted(flanks) if k in selected]
    _write_csv(out / BILATERAL, BILATERAL_COLUMNS, [_bilateral_row(b) for b in rows])
    files = sorted(p for p in out.rglob("*") if p.is_file())
    return WildbookResult(out, files, len(sheet), len(selected) - len(sheet), written, rows,
                          {s: chosen[s] for s in species},
                          {p.video.video_id: p.positions for p in plans})


@dataclass(frozen=True)
class _Crop:
    file: str
    frame: int
    source_frame: int
    face: str
    rank: int
    viewpoint: str | None
    q: float
    e: float | None
    occlusion_pct: float | None
    grade: str | None
    box: tuple[int, int, int, int]
    row: int
    """The crop's row in its `VideoExport`."""

    @property
    def keywords(self) -> list[str]:
        words = [self.viewpoint, KEYWORD_FACE[self.face],
                 f"grade-{self.grade}" if self.grade else None]
        return [w for w in words if w]


@dataclass(frozen=True)
class _Encounter:
    track_id: int
    species: str
    time: dt.datetime
    lat: float | None
    lon: float | None
    crops: list[_Crop]


@dataclass(frozen=True)
class _Plan:
    video: VideoExport
    encounters: list[_Encounter]
    positions: str


def _plan(session: Session, video: VideoExport, per_face: int,
          date: dt.datetime | None) -> _Plan:
    row_of = {(int(t), int(f)): i for i, (t, f) in enumerate(zip(
        video.track_ids.tolist(), video.frames.tolist(), strict=True))}
    # Each exemplar with its frame's viewpoint and its face's grade there: the rows the
    # crops need, not the video's every face row.
    exemplars = session.rows(
        "SELECT e.track_id, e.face, e.rank, e.frame, e.q, e.e, v.wildbook, v.occlusion_pct, "
        "fv.grade FROM exemplars e LEFT JOIN frame_viewpoints v USING (video_id, track_id, "
        "frame) LEFT JOIN face_visibility fv USING (video_id, track_id, frame, face) "
        "WHERE e.video_id = ? ORDER BY e.track_id, e.face, e.rank", [video.video_id])
    telemetry = telemetry_of(session, video.video_id)
    where, positions = encounter_positions(video, telemetry)
    chosen: dict[int, dict[str, list[dict[str, Any]]]] = {}
    for r in exemplars:
        if (r["track_id"], r["frame"]) not in row_of:
            continue  # not among the exported boxes
        faces = chosen.setdefault(r["track_id"], {})
        if len(faces.setdefault(r["face"], [])) < per_face:
            faces[r["face"]].append(r)
    encounters = []
    for track, faces in sorted(chosen.items()):
        scores = {(face, r["frame"]): r["q"] for face, rows in faces.items() for r in rows}
        shown_under, _ = place_exemplars({f: [r["frame"] for r in rows]
                                          for f, rows in faces.items()}, scores)
        crops = []
        for face, rows in faces.items():
            for rank, r in enumerate(rows, start=1):
                if r["frame"] not in shown_under[face]:
                    continue
                i = row_of[track, r["frame"]]
                camera = video.cameras[r["frame"]]
                crops.append(_Crop(
                    f"{video.video_id}_t{track}_{face}_f{r['frame']}.jpg", r["frame"],
                    int(camera.source_frame), face, rank, r["wildbook"], r["q"], r["e"],
                    r["occlusion_pct"], r["grade"], _crop_box(video, i), i))
        crops.sort(key=lambda c: (list(KEYWORD_FACE).index(c.face), c.rank))
        first = min(i for i, t in enumerate(video.track_ids.tolist()) if t == track)
        frame = int(video.frames[first])
        time = telemetry["frames"].get(frame, {}).get("local_time") or date
        if time is None:
            raise ExportError(f"video {video.video_id!r} has no clock in its telemetry and "
                              "Wildbook needs each encounter's date: pass --date, e.g. "
                              "--date 2024-01-31; nothing was written")
        lat, lon = positions.get(first, (None, None))
        encounters.append(_Encounter(track, video.classes[first], time, lat, lon, crops))
    return _Plan(video, encounters, where)


def encounter_positions(video: VideoExport, telemetry: dict[str, Any]
                        ) -> tuple[str, dict[int, tuple[float, float]]]:
    """Where each box is (row -> lat, lon), and from what: the animal on the map, else
    the drone's GPS, else nothing."""
    if unplaceable(video, telemetry) is None:
        placed = place_boxes(video, telemetry)
        return "animal", {int(r): (float(la), float(lo)) for r, la, lo in zip(
            placed["row"], placed["lat"], placed["lon"], strict=True)}
    frames = telemetry["frames"]
    drone = {i: (frames[f]["lat"], frames[f]["lon"]) for i, f in enumerate(
        video.frames.tolist()) if f in frames and frames[f]["lat"] is not None
        and frames[f]["lon"] is not None}
    return ("drone" if drone else "none"), drone


def _crop_box(video: VideoExport, row: int) -> tuple[int, int, int, int]:
    """The crop of ``row``: its mask's box, else its projected box, with `MARGIN` of its
    size added and clipped to the image (x1, y1, x2, y2, ends exclusive)."""
    box = video.bbox2d[row]
    if not np.all(np.isfinite(box)):
        camera = video.cameras[int(video.frames[row])]
        corners = transform_points(invert_pose(camera.cam2world), video.boxes[row].corners()[0])
        extent = image_extent(corners, camera.K)
        box = np.array(extent if extent else (0, 0, video.width, video.height), float)
        box[2:] += 1.0  # pixel centres to exclusive ends
    pad = MARGIN * (box[2:] - box[:2]) + 4
    x1, y1 = np.maximum(np.floor(box[:2] - pad), 0).astype(int)
    x2, y2 = np.minimum(np.ceil(box[2:] + pad), [video.width, video.height]).astype(int)
    if x2 <= x1 or y2 <= y1:
        return 0, 0, video.width, video.height
    return int(x1), int(y1), int(x2), int(y2)


def _write_crops(out: Path, plan: _Plan) -> list[Path]:
    """Decode each crop's frame once and write its crops."""
    wanted: dict[int, list[_Crop]] = {}
    for e in plan.encounters:
        for c in e.crops:
            wanted.setdefault(c.frame, []).append(c)
    cameras = plan.video.cameras
    frames = [SampledFrame(f, int(cameras[f].source_frame), float(cameras[f].t))
              for f in sorted(wanted)]
    written = []
    for decoded in read_frames(plan.video.path, frames):
        for c in wanted[decoded.frame]:
            x1, y1, x2, y2 = c.box
            path = inside(out, f"media/{c.file}")
            bgr = cv2.cvtColor(decoded.rgb[y1:y2, x1:x2], cv2.COLOR_RGB2BGR)
            if not cv2.imwrite(str(path), bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]):
                raise ExportError(f"{path}: could not write the crop")
            written.append(path)
    return written


def _taxa(species: Sequence[str], given: Mapping[str, tuple[str, str]]
          ) -> dict[str, tuple[str, str]]:
    """Each species' binomial: ``given``, a class that is one already, or `DEFAULT_TAXA`;
    a species with none is refused, naming ``--taxon``."""
    out = {}
    for name in species:
        match = _BINOMIAL.match(name)
        binomial = given.get(name) or (match and (match[1], match[2])) or DEFAULT_TAXA.get(
            name.lower())
        if not binomial:
            raise InputError(f"species {name!r} has no scientific name for Wildbook: pass "
                             f"--taxon {name}=\"Genus epithet\"")
        out[name] = binomial
    return out


def _float(value: float | None, digits: int) -> str:
    if value is None or not math.isfinite(value):
        return ""
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)


def _bilateral_row(b: Bilateral) -> list[Any]:
    return [b.video_id, b.track_id, b.species or "", "yes" if b.complete else "no",
            ";".join(b.missing), b.left.grade or "", "" if b.left.frame is None else b.left.frame,
            b.right.grade or "", "" if b.right.frame is None else b.right.frame,
            b.left.suggestion or "", b.right.suggestion or ""]
