"""Drone telemetry readers: DJI SRT sidecars (every family in docs/architecture.md §6.5) and
AirData flight-log CSV, one `Cue` per record.

Fields and where they come from:

- ``lat``, ``lon``: ``[latitude]``/``[longitude]`` (also the misspelt ``longtitude``) or a
  ``GPS(...)`` tuple, which is (lon, lat, satellites) in the legacy and P4 RTK families but
  (lat, lon, altitude ``…M``) in the M300 legacy-camera family; the file's order is told by
  that ``M`` suffix. GPS (0, 0) means no fix yet and becomes None.
- ``rel_alt`` (metres above the take-off point): ``[rel_alt]``, ``BAROMETER``, ``Hb`` or
  ``H`` (P4 / P4 RTK height above home). ``abs_alt`` (metres above sea level):
  ``[abs_alt]``, or ``[altitude]``, which the single-altitude families (Air 2, Air 2S) write
  as MSL. The M300 tuple's third value (``0.0M`` while ``BAROMETER`` climbs) is not a usable
  altitude and is ignored, as is ``HOME``.
- ``focal_len`` (mm, 35 mm equivalent, lens only; the effective focal length is
  ``focal_len * dzoom_ratio``), ``fnum``, ``dzoom_ratio``: inside brackets DJI writes either
  decimals (``24.00``, ``2.8``, ``1.00``) or scaled integers (family C: ``focal_len 240``
  = 24 mm, ``fnum 280`` = f/2.8; M300 H20: ``dzoom_ratio 10000`` = 1x). A bracketed value
  without a decimal point is the scaled integer. Legacy ``F/11`` is always an f-number.
- ``shutter``: exposure time in seconds. ``1/500.0`` is a fraction; the legacy bare numbers
  (``Shutter:60``, ``SS 400``, ``TV:60``) are its denominator.
- ``gimbal_*`` degrees: ``[gb_yaw gb_pitch gb_roll]`` or P4 RTK ``G.PRY (pitch, roll, yaw)``;
  ``drone_*`` (the aircraft body): ``[drone_yaw …]``, ``F.PRY (pitch, roll, yaw)`` or
  ``[Drone: Yaw:…, Pitch:…, Roll:…]``. Pitch -90 is nadir.
- ``timestamp``: naive local time as DJI writes it (AirData: naive UTC, ``datetime(utc)``).
- ``start``/``end``: seconds of video time from the SRT timecode. Frame counters skip and
  start at 0, 1 or 218, so frames are matched by time (`match_frames`), never by counter.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Iterator
from dataclasses import dataclass, fields
from datetime import datetime
from pathlib import Path

import numpy as np

from wildlift.errors import TelemetryError

FEET_M = 0.3048
HALF_MS = 0.0005  # SRT timecodes are rounded to the millisecond


@dataclass(frozen=True)
class Cue:
    """One telemetry record. ``index``: 0-based position of the cue in the file (a dropped,
    unreadable cue keeps its place); ``line``: 1-based line where it starts; the other
    fields as the module docstring says, None where the file has no such value."""

    index: int
    line: int
    start: float | None = None
    end: float | None = None
    frame_count: int | None = None
    timestamp: datetime | None = None
    lat: float | None = None
    lon: float | None = None
    rel_alt: float | None = None
    abs_alt: float | None = None
    focal_len: float | None = None
    dzoom_ratio: float | None = None
    gimbal_pitch: float | None = None
    gimbal_roll: float | None = None
    gimbal_yaw: float | None = None
    drone_pitch: float | None = None
    drone_roll: float | None = None
    drone_yaw: float | None = None
    iso: float | None = None
    shutter: float | None = None
    fnum: float | None = None


CUE_FIELDS = tuple(f.name for f in fields(Cue))
# What makes a cue worth keeping: a value beyond its place, timecode and counter.
_VALUE_FIELDS = CUE_FIELDS[5:]


@dataclass(frozen=True)
class TelemetryTrack:
    """The cues of one file. ``family``: ``dji-srt-legacy`` (A), ``dji-srt-p4rtk`` (A'),
    ``dji-srt-m300`` (B), ``dji-srt-brackets`` (C, D, E, F), ``dji-srt-no-timecode`` (C') or
    ``airdata-csv``. ``skipped``: (line, reason) of what could not be read."""

    source: str
    family: str
    cues: tuple[Cue, ...]
    skipped: tuple[tuple[int, str], ...] = ()

    def rows(self) -> list[dict[str, object]]:
        """One dict per cue, keys in `Cue` field order (for JSON or CSV)."""
        return [{name: getattr(cue, name) for name in CUE_FIELDS} for cue in self.cues]


# --- SRT ------------------------------------------------------------------------------

_TIMECODE = re.compile(
    r"\s*(\d+):(\d{1,2}):(\d{1,2})[,.](\d{1,3})\s*-->\s*(\d+):(\d{1,2}):(\d{1,2})[,.](\d{1,3})\s*"
)
# 2017.8.5 14:11:51 | 2022-08-07 13:40:40,774,808 (ms, µs) | 2021-12-25 12:27:52.373
_DATE = re.compile(
    r"(\d{4})[-./](\d{1,2})[-./](\d{1,2})[ T]+(\d{1,2}):(\d{2}):(\d{2})(?:([.,])(\d+)(?:,(\d+))?)?"
)
_TAG = re.compile(r"<[^>]*>")
_TUPLE = re.compile(r"\b(GPS|HOME|F\.PRY|G\.PRY)\s*\(([^()]*)\)", re.IGNORECASE)
_BRACKET = re.compile(r"\[([^\[\]]*)\]")
# `[Drone: Yaw:-146.0, Pitch:-0.6]`: a head key whose value is another key names a group.
_GROUP = re.compile(r"\s*([A-Za-z]\w*)\s*:\s*(?=[A-Za-z_]\w*\s*:)")
# key : value, where the value never swallows the next key (`EV: Fnum:2.2`).
_PAIR = re.compile(r"(?<![\w.])([A-Za-z_][\w.]*)\s*:\s*(?![A-Za-z_][\w.]*\s*:)([^\s,\[\]]*)")
# `F/5.6, SS 400, ISO 100, H 85.80m`: the legacy comma-separated items.
_ITEM = re.compile(r"\s*([A-Za-z][A-Za-z.]*/?)\s*([-+]?\.?\d\S*|n/a)\s*")
_NUMBER = re.compile(r"([-+]?(?:\d+(?:\.\d*)?|\.\d+))\s*(?:°|º|m/s|mm|ms|m|M)?")
# The third tuple value carries a metre suffix only where latitude comes first (M300).
_LAT_FIRST_GPS = re.compile(r"\bGPS\s*\([^()]*,[^(),]*\d\s*[mM]\s*\)")

_ALIASES = {
    "latitude": "lat", "lat": "lat",
    "longitude": "lon", "longtitude": "lon", "lon": "lon", "lng": "lon",
    "rel_alt": "rel_alt", "barometer": "rel_alt", "hb": "rel_alt", "h": "rel_alt",
    "abs_alt": "abs_alt", "altitude": "abs_alt",
    "focal_len": "focal_len",
    "dzoom_ratio": "dzoom_ratio", "dzoom": "dzoom_ratio",
    "gb_pitch": "gimbal_pitch", "gb_roll": "gimbal_roll", "gb_yaw": "gimbal_yaw",
    "drone_pitch": "drone_pitch", "drone_roll": "drone_roll", "drone_yaw": "drone_yaw",
    "iso": "iso",
    "shutter": "shutter", "ss": "shutter", "tv": "shutter",
    "fnum": "fnum", "f/": "fnum", "ir": "fnum",
    "framecnt": "frame_count", "srtcnt": "frame_count",
}
_SCALE = {"focal_len": 10.0, "fnum": 100.0, "dzoom_ratio": 10000.0}  # bracketed integers
_LIMITS = {"lat": 90.0, "lon": 180.0}


def _quote(text: str, width: int = 40) -> str:
    return repr(text if len(text) <= width else text[: width - 1] + "…")


def _number(raw: str) -> tuple[float, bool]:
    """The value of ``raw`` (unit suffixes dropped) and whether it had a decimal point."""
    match = _NUMBER.fullmatch(raw.strip())
    if not match:
        raise ValueError
    return float(match.group(1)), "." in match.group(1)


def _value(field: str, raw: str, bracketed: bool) -> float | int:
    if field == "frame_count":
        return int(raw)
    if field == "shutter" and "/" in raw:
        numerator, _, denominator = raw.partition("/")
        return _number(numerator)[0] / _number(denominator)[0]
    if field == "fnum":
        raw = raw.lstrip("Ff/")
    value, decimal = _number(raw)
    if field == "shutter" and not bracketed:
        return 1.0 / value  # legacy files write the denominator only
    if bracketed and not decimal and field in _SCALE:
        return value / _SCALE[field]
    if abs(value) > _LIMITS.get(field, np.inf):
        raise ValueError
    return value


def _date(match: re.Match[str]) -> datetime:
    y, mo, d, h, mi, s, sep, frac, micro = match.groups()
    if sep == ",":  # `,774,808`: milliseconds, then microseconds
        us = int(frac) * 1000 + (int(micro[:3]) if micro else 0)
    else:
        us = int((frac or "0").ljust(6, "0")[:6])
    return datetime(int(y), int(mo), int(d), int(h), int(mi), int(s), us)  # noqa: DTZ001 (DJI writes zone-less local time)


class _Line:
    """What one payload line says: values by field (first one wins) and problems."""

    def __init__(self, text: str, lat_first: bool) -> None:
        self.values: dict[str, object] = {}
        self.problems: list[str] = []
        self.recognised = False
        text = self._dates(text)
        text = _TUPLE.sub(lambda m: self._tuple(m, lat_first), text)
        text = _BRACKET.sub(self._bracket, text)
        self._pairs(text, bracketed=False)
        for item in text.split(","):
            if ":" not in item and (match := _ITEM.fullmatch(item)):
                self.recognised = True
                self._set(match.group(1).lower(), match.group(2), bracketed=False)

    def _dates(self, text: str) -> str:
        match = _DATE.search(text)
        if not match:
            return text
        self.recognised = True
        try:
            self.values.setdefault("timestamp", _date(match))
        except (ValueError, OverflowError):
            self.problems.append(f"unreadable date {_quote(match.group(0))}")
        return text[: match.start()] + " " + text[match.end():]

    def _tuple(self, match: re.Match[str], lat_first: bool) -> str:
        self.recognised = True
        name, parts = match.group(1).upper(), match.group(2).split(",")
        if name == "HOME":
            return " "
        try:
            numbers = [_number(part)[0] for part in parts[:3]]
            if name == "GPS":
                lat, lon = numbers[:2] if lat_first else numbers[1::-1]
                if abs(lat) > 90 or abs(lon) > 180:
                    raise ValueError
                self.values.setdefault("lat", lat)
                self.values.setdefault("lon", lon)
            else:
                kind = "gimbal" if name == "G.PRY" else "drone"
                for axis, number in zip(("pitch", "roll", "yaw"), numbers, strict=True):
                    self.values.setdefault(f"{kind}_{axis}", number)
        except ValueError:
            self.problems.append(f"unreadable {name} {_quote(match.group(0))}")
        return " "

    def _bracket(self, match: re.Match[str]) -> str:
        self.recognised = True
        inner, prefix = match.group(1), ""
        if group := _GROUP.match(inner):
            prefix, inner = group.group(1).lower() + "_", inner[group.end():]
        self._pairs(inner, bracketed=True, prefix=prefix)
        return " "

    def _pairs(self, text: str, bracketed: bool, prefix: str = "") -> None:
        for key, raw in _PAIR.findall(text):
            self.recognised = True
            self._set(prefix + key.lower(), raw, bracketed)

    def _set(self, key: str, raw: str, bracketed: bool) -> None:
        field = _ALIASES.get(key)
        if field is None or not raw or field in self.values:
            return
        try:
            self.values[field] = _value(field, raw, bracketed)
        except (ValueError, ZeroDivisionError):
            self.problems.append(f"unreadable {key} value {_quote(raw)}")


def _digits(line: str) -> bool:
    return line.isascii() and line.isdigit()


def _timecode(line: str) -> tuple[float, float]:
    match = _TIMECODE.fullmatch(line)
    if not match:
        raise ValueError
    n = [int(g) for g in match.groups()]
    n[3], n[7] = int(match.group(4).ljust(3, "0")), int(match.group(8).ljust(3, "0"))
    return (n[0] * 3600 + n[1] * 60 + n[2] + n[3] / 1000,
            n[4] * 3600 + n[5] * 60 + n[6] + n[7] / 1000)


def _blocks(lines: list[str]) -> tuple[list[tuple[int, int | None, int, int]], int]:
    """Cue blocks as (start line, timecode line or None, first body line, body end), all
    0-based, and the line where the first cue starts.

    With timecodes every ``-->`` line opens a cue, its number line being the non-empty line
    just before it; without, a cue opens at a number line whose next non-empty line is a
    date (C'). Anything else, blank lines and bare ``0`` lines included (E'), stays in the
    cue it follows."""
    nonblank = [i for i, line in enumerate(lines) if line.strip()]
    following = dict(zip(nonblank, nonblank[1:], strict=False))
    previous = {after: before for before, after in following.items()}
    heads: list[tuple[int, int | None]] = []
    if any("-->" in line for line in lines):
        for i in (i for i in nonblank if "-->" in lines[i]):
            before = previous.get(i)
            numbered = before is not None and _digits(lines[before].strip())
            heads.append((before if numbered else i, i))
    else:
        for i in nonblank:
            after = following.get(i)
            if _digits(lines[i].strip()) and after is not None and _DATE.match(
                    _TAG.sub("", lines[after]).strip()):
                heads.append((i, None))
    ends = [start for start, _ in heads[1:]] + [len(lines)]
    blocks = [(start, tc, (tc if tc is not None else start) + 1, end)
              for (start, tc), end in zip(heads, ends, strict=False)]
    return blocks, heads[0][0] if heads else len(lines)


def _family(text: str, timecoded: bool) -> str:
    if not timecoded:
        return "dji-srt-no-timecode"
    if _BRACKET.search(text):
        return "dji-srt-brackets"
    if re.search(r"\b[FG]\.PRY\s*\(", text):
        return "dji-srt-p4rtk"
    return "dji-srt-m300" if _LAT_FIRST_GPS.search(text) else "dji-srt-legacy"


def _normalise(text: str) -> str:
    return text.removeprefix("\ufeff").replace("\r\n", "\n").replace("\r", "\n")


def _no_cue(source: str, problems: list[tuple[int, str]]) -> TelemetryError:
    line, reason = problems[0] if problems else (1, "the file is empty")
    return TelemetryError(
        f"{source}: no telemetry cue could be parsed (first problem: line {line}: {reason})")


def parse_srt(text: str, source: str = "<text>") -> TelemetryTrack:
    """Every cue of a DJI SRT file; raises `TelemetryError` when none is usable."""
    text = _normalise(text)
    lines = text.split("\n")
    blocks, first = _blocks(lines)
    skipped = [(i + 1, f"outside any cue: {_quote(lines[i].strip())}")
               for i in range(first) if lines[i].strip()]
    if not blocks:
        problems = [(n, "no cue in the file (a cue starts with a number line, then a '-->' "
                        f"timecode or a date line), only lines like {_quote(lines[n - 1].strip())}")
                    for n, _ in skipped[:1]]
        raise _no_cue(source, problems)
    lat_first = bool(_LAT_FIRST_GPS.search(text))
    cues = []
    for index, (start, tc, body, end) in enumerate(blocks):
        values: dict[str, object] = {}
        if tc is not None:
            if start == tc:
                skipped.append((tc + 1, "cue has no number line before its timecode"))
            try:
                values["start"], values["end"] = _timecode(lines[tc])
            except ValueError:
                skipped.append((tc + 1, f"unreadable timecode {_quote(lines[tc].strip())}"))
                continue
        for i in range(body, end):
            line = _TAG.sub("", lines[i]).strip()
            if not line or _digits(line):
                continue
            parsed = _Line(line, lat_first)
            skipped += [(i + 1, problem) for problem in parsed.problems]
            if not parsed.recognised:
                skipped.append((i + 1, f"unrecognised line {_quote(line)}"))
            for field, value in parsed.values.items():
                values.setdefault(field, value)
        if values.get("lat") == 0 and values.get("lon") == 0:
            values["lat"] = values["lon"] = None  # no GPS fix yet
        if not any(values.get(field) is not None for field in _VALUE_FIELDS):
            skipped.append((start + 1, "cue has no telemetry value"))
            continue
        cues.append(Cue(index=index, line=start + 1, **values))
    if not cues:
        raise _no_cue(source, skipped)
    return TelemetryTrack(source, _family(text, blocks[0][1] is not None), tuple(cues),
                          tuple(sorted(skipped)))


# --- AirData CSV ----------------------------------------------------------------------

# `name (unit)`; the name's trailing blanks are stripped after, since a lazy name before
# `\s*` backtracks cubically over a long run of blanks.
_HEADER = re.compile(r"([^()]*)\(([^()]*)\)")
_AIRDATA = {  # column name -> Cue field; lengths convert by the header's unit
    "latitude": "lat", "longitude": "lon",
    "height_above_takeoff": "rel_alt", "altitude_above_sealevel": "abs_alt",
    "gimbal_heading": "gimbal_yaw", "gimbal_pitch": "gimbal_pitch", "gimbal_roll": "gimbal_roll",
    "compass_heading": "drone_yaw", "pitch": "drone_pitch", "roll": "drone_roll",
}
_LENGTH_UNITS = {"feet": FEET_M, "ft": FEET_M, "meters": 1.0, "metres": 1.0, "m": 1.0}


def _looks_like_airdata(text: str) -> bool:
    head = next((line for line in text.split("\n") if line.strip()), "").lower()
    return "," in head and "latitude" in head and "time(millisecond)" in head


def _csv_rows(lines: list[str]) -> Iterator[tuple[int, list[str] | None, str | None]]:
    """(line, cells or None, problem) per CSV row: a row csv cannot read (a field over its
    128 KiB limit) is reported, not raised, so the rows after it still count."""
    reader = csv.reader(lines)
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as error:
            yield reader.line_num, None, str(error)
            continue
        yield reader.line_num, row, None


def parse_airdata(text: str, source: str = "<text>") -> TelemetryTrack:
    """An AirData flight-log CSV, one cue per row. ``start`` is seconds after the first row
    with ``isVideo`` 1 (the video start; the first row when the log has no video flag),
    from ``time(millisecond)``; ``timestamp`` is ``datetime(utc)`` (1 s resolution)."""
    lines = _normalise(text).split("\n")
    rows = _csv_rows(lines)
    _, header, problem = next(rows, (1, [], None))
    if header is None:
        raise TelemetryError(f"{source}: line 1: unreadable header ({problem})")
    columns: dict[str, tuple[int, float]] = {}
    for position, cell in enumerate(header):
        match = _HEADER.fullmatch(cell.strip())
        name, unit = (match.group(1).rstrip(), match.group(2)) if match else (cell.strip(), "")
        name, unit = name.lower(), unit.lower()
        scale = 1.0
        if name in ("height_above_takeoff", "altitude_above_sealevel"):
            if unit not in _LENGTH_UNITS:
                raise TelemetryError(f"{source}: line 1: unknown length unit in {cell.strip()!r}")
            scale = _LENGTH_UNITS[unit]
        columns.setdefault(name, (position, scale))
    if "time" not in columns:
        raise _no_cue(source, [(1, "no time(millisecond) column in the header")])
    records: list[tuple[int, float, dict[str, object]]] = []
    skipped: list[tuple[int, str]] = []
    video_ms: float | None = None
    for line, row, problem in rows:
        if row is None:
            skipped.append((line, f"unreadable row ({problem})"))
            continue
        if not any(cell.strip() for cell in row):
            continue
        if len(row) != len(header):
            skipped.append((line, f"{len(row)} fields where the header has {len(header)}"))
            continue
        cells = {name: row[position].strip() for name, (position, _) in columns.items()}
        try:
            ms = float(cells["time"])
        except ValueError:
            skipped.append((line, f"unreadable time(millisecond) {_quote(cells['time'])}"))
            continue
        values: dict[str, object] = {}
        for name, field in _AIRDATA.items():
            if cells.get(name):
                try:
                    value = float(cells[name]) * columns[name][1]
                    if abs(value) > _LIMITS.get(field, np.inf):
                        raise ValueError
                    values[field] = value
                except ValueError:
                    skipped.append((line, f"unreadable {name} value {_quote(cells[name])}"))
        if cells.get("datetime"):
            try:
                values["timestamp"] = datetime.fromisoformat(cells["datetime"])
            except ValueError:
                skipped.append((line, f"unreadable datetime(utc) {_quote(cells['datetime'])}"))
        if values.get("lat") == 0 and values.get("lon") == 0:
            values["lat"] = values["lon"] = None
        if video_ms is None and cells.get("isvideo", "").lower() in ("1", "1.0", "true"):
            video_ms = ms
        records.append((line, ms, values))
    if not records:
        raise _no_cue(source, skipped or [(2, "no data row after the header")])
    zero = records[0][1] if video_ms is None else video_ms
    cues = tuple(Cue(index=i, line=line, start=(ms - zero) / 1000.0, **values)
                 for i, (line, ms, values) in enumerate(records))
    return TelemetryTrack(source, "airdata-csv", cues, tuple(skipped))


# --- Files and frame matching ---------------------------------------------------------

def read_telemetry(path: str | Path) -> TelemetryTrack:
    """Read an SRT or AirData CSV file, told apart by content (UTF-8 with or without BOM,
    falling back to Latin-1)."""
    try:
        data = Path(path).read_bytes()
    except OSError as error:
        raise TelemetryError(f"{path}: cannot read: {error.strerror}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    if _looks_like_airdata(text):
        return parse_airdata(text, str(path))
    return parse_srt(text, str(path))


def cue_times(track: TelemetryTrack) -> tuple[np.ndarray, np.ndarray, list[Cue]]:
    """(start, end or NaN) seconds of the cues that have a time, and those cues. Without
    timecodes, the time is the timestamp's offset from the first cue's."""
    if any(cue.start is not None for cue in track.cues):
        timed = [cue for cue in track.cues if cue.start is not None]
        starts = [cue.start for cue in timed]
    else:
        timed = [cue for cue in track.cues if cue.timestamp is not None]
        if not timed:
            raise TelemetryError(f"{track.source}: no cue has a time to match frames to")
        zero = timed[0].timestamp
        starts = [(cue.timestamp - zero).total_seconds() for cue in timed]
    ends = [np.nan if cue.end is None else cue.end for cue in timed]
    return np.asarray(starts, dtype=float), np.asarray(ends, dtype=float), timed


def match_frames(track: TelemetryTrack, times: np.ndarray,
                 tolerance: float | None = None) -> list[Cue | None]:
    """The cue of each video time (seconds): the one whose [start, end) holds it, else the
    nearest cue within ``tolerance`` seconds (its interval, or its start when it has no end),
    else None. The default tolerance is half the median cue spacing: 0.5 s in 1 Hz files.
    By time only: frame counters skip and start anywhere."""
    starts, ends, timed = cue_times(track)
    order = np.argsort(starts, kind="stable")
    starts, ends = starts[order], ends[order]
    if tolerance is None:
        spacing = np.diff(starts)
        tolerance = 0.5 * float(np.median(spacing)) if spacing.size else 0.0
    # A frame up to half a millisecond before a cue's rounded start is that cue's.
    t = np.asarray(times, dtype=float).ravel() + HALF_MS
    below = np.searchsorted(starts, t, side="right") - 1  # last cue starting at or before t
    after = np.clip(below + 1, 0, len(starts) - 1)
    below_ok = np.clip(below, 0, None)
    reach = np.where(np.isnan(ends[below_ok]), starts[below_ok], ends[below_ok])
    gap_below = np.where(below >= 0, np.maximum(t - reach, 0.0), np.inf)  # 0 inside
    gap_after = np.where(below + 1 < len(starts), starts[after] - t, np.inf)
    nearest = np.where(gap_after < gap_below, after, below_ok)
    close = np.minimum(gap_below, gap_after) <= tolerance
    return [timed[order[i]] if ok else None for i, ok in zip(nearest.tolist(), close.tolist(),
                                                            strict=True)]
