"""DJI-style telemetry for a simulated flight: one SRT cue per video frame.

The cue layout is that of the gimbal-reporting DJI families (docs/architecture.md §6.5,
families D'/E: ``FrameCnt``, ``DiffTime``, a local timestamp, ``[focal_len]``,
``[dzoom_ratio]``, ``[latitude]``, ``[longitude]``, ``[rel_alt ... abs_alt ...]``,
``[gb_yaw ... gb_pitch ... gb_roll ...]``), rounded as DJI rounds: 6 decimals of
degrees, 3 of metres, 1 of gimbal degrees. ``focal_len`` is the lens's 35 mm-equivalent
focal length and ``dzoom_ratio`` the digital zoom, so the effective focal length is
their product.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np

WGS84_A = 6378137.0  # the WGS84 ellipsoid: semi-major axis (m) and first eccentricity squared
WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class Telemetry:
    """Per frame (F,): ``lat``, ``lon`` degrees; ``rel_alt`` metres above the take-off
    point; ``abs_alt`` metres above sea level; gimbal ``yaw``, ``pitch``, ``roll`` degrees;
    ``focal_len`` mm (35 mm equivalent, lens only) and ``dzoom_ratio``; ``times`` seconds."""

    lat: np.ndarray
    lon: np.ndarray
    rel_alt: np.ndarray
    abs_alt: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    focal_len: np.ndarray
    dzoom_ratio: np.ndarray
    times: np.ndarray


def enu_to_latlon(x: np.ndarray, y: np.ndarray, lat0: float, lon0: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Latitude and longitude (degrees, WGS84) of local east/north offsets (m) from
    (lat0, lon0), through the ellipsoid's radii of curvature there: the meridian's for
    north, the prime vertical's for east. Off by centimetres over a kilometre (a sphere
    would be off by up to 0.7 % north-south)."""
    s2 = np.sin(np.radians(lat0)) ** 2
    meridian = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5
    prime_vertical = WGS84_A / np.sqrt(1 - WGS84_E2 * s2)
    lat = lat0 + np.degrees(np.asarray(y) / meridian)
    lon = lon0 + np.degrees(np.asarray(x) / (prime_vertical * np.cos(np.radians(lat0))))
    return lat, lon


def flight_telemetry(eye: np.ndarray, gimbal: np.ndarray, zoom: np.ndarray, times: np.ndarray,
                     *, home: tuple[float, float, float], takeoff_ground_z: float,
                     lens_focal_mm: float = 24.0) -> Telemetry:
    """Telemetry of camera centres ``eye (F, 3)`` (ENU metres) and ``gimbal (F, 3)``."""
    lat, lon = enu_to_latlon(eye[:, 0], eye[:, 1], home[0], home[1])
    rel_alt = eye[:, 2] - takeoff_ground_z
    return Telemetry(
        lat=lat, lon=lon, rel_alt=rel_alt, abs_alt=home[2] + eye[:, 2],
        yaw=gimbal[:, 0], pitch=gimbal[:, 1], roll=gimbal[:, 2],
        focal_len=np.full(len(times), lens_focal_mm), dzoom_ratio=np.asarray(zoom, dtype=float),
        times=np.asarray(times, dtype=float),
    )


def _timecode(seconds: float) -> str:
    ms = int(round(seconds * 1000))
    h, rest = divmod(ms, 3_600_000)
    m, rest = divmod(rest, 60_000)
    s, ms = divmod(rest, 1000)
    return f"{h:02d}:{m:02d}:{s:02d},{ms:03d}"


def _signed(value: float, digits: int) -> str:
    # DJI never writes "-0.0".
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def srt_text(telemetry: Telemetry, fps: float, start: datetime) -> str:
    """The SRT file (CRLF-free, UTF-8) with one cue per frame; ``start`` is the local
    (zone-less, as DJI writes it) time of the first frame."""
    if start.tzinfo is not None:
        raise ValueError("DJI timestamps are local times without a zone: pass a naive datetime")
    frame_ms = int(round(1000.0 / fps))
    lines: list[str] = []
    for i, t in enumerate(telemetry.times.tolist()):
        stamp = start + timedelta(milliseconds=int(round(t * 1000)))
        lines += [
            str(i + 1),
            f"{_timecode(t)} --> {_timecode(t + 1.0 / fps)}",
            f'<font size="28">FrameCnt: {i + 1}, DiffTime: {frame_ms}ms',
            stamp.strftime("%Y-%m-%d %H:%M:%S.") + f"{stamp.microsecond // 1000:03d}",
            "[iso: 100] [shutter: 1/1000.0] [fnum: 2.8] [ev: 0] [ct: 5500] [color_md: default] "
            f"[focal_len: {telemetry.focal_len[i]:.2f}] "
            f"[dzoom_ratio: {telemetry.dzoom_ratio[i]:.2f}], "
            f"[latitude: {_signed(telemetry.lat[i], 6)}] "
            f"[longitude: {_signed(telemetry.lon[i], 6)}] "
            f"[rel_alt: {_signed(telemetry.rel_alt[i], 3)} "
            f"abs_alt: {_signed(telemetry.abs_alt[i], 3)}] "
            f"[gb_yaw: {_signed(telemetry.yaw[i], 1)} gb_pitch: {_signed(telemetry.pitch[i], 1)} "
            f"gb_roll: {_signed(telemetry.roll[i], 1)}] </font>",
            "",
        ]
    return "\n".join(lines)
