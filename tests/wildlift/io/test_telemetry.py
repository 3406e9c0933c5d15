"""Telemetry parsers against every real DJI SRT sample, the families without a real sample
(docs/architecture.md §6.5), AirData CSV, damaged input and frame matching."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wildlift.errors import TelemetryError
from wildlift.io.telemetry import (
    CUE_FIELDS,
    Cue,
    TelemetryTrack,
    match_frames,
    parse_airdata,
    parse_srt,
    read_telemetry,
)
from wildlift.sim import build_scene
from wildlift.sim.telemetry import flight_telemetry, srt_text

DATA = Path(__file__).parents[2] / "data" / "telemetry"
NO_GIMBAL = dict(gimbal_pitch=None, gimbal_roll=None, gimbal_yaw=None)
NO_DRONE = dict(drone_pitch=None, drone_roll=None, drone_yaw=None)


def when(*parts: int) -> datetime:
    return datetime(*parts)  # noqa: DTZ001 (DJI writes zone-less local time)


def check(cue: Cue, **expected) -> None:
    for name, value in expected.items():
        got = getattr(cue, name)
        if isinstance(value, float):
            assert got == pytest.approx(value, abs=1e-9), name
        else:
            assert got == value, name


# (file, family, cues, [(position, expected fields)]): values read off the files by hand.
REAL = [
    ("callmarcus_Avata360_clip.SRT", "dji-srt-brackets", 5, [
        (0, dict(index=0, line=1, frame_count=1, start=0.0, end=0.041,
                 timestamp=when(2026, 5, 27, 13, 10, 0, 15000), lat=53.365080, lon=6.460739,
                 rel_alt=5.4, abs_alt=-124.744, focal_len=28.0, dzoom_ratio=1.0,
                 gimbal_yaw=-162.8, gimbal_pitch=0.0, gimbal_roll=0.0, **NO_DRONE,
                 iso=200.0, shutter=1 / 6400, fnum=1.9)),
        (4, dict(index=4, line=25, frame_count=5, start=0.166, end=0.207,
                 timestamp=when(2026, 5, 27, 13, 10, 0, 181000), lat=53.365080,
                 lon=6.460739, rel_alt=5.4, abs_alt=-124.744, gimbal_yaw=-162.8,
                 gimbal_pitch=0.0, gimbal_roll=0.0)),
    ]),
    ("callmarcus_Mini5PRO_clip.SRT", "dji-srt-brackets", 5, [
        (0, dict(index=0, line=1, frame_count=1, start=0.0, end=0.04,
                 timestamp=when(2026, 5, 27, 13, 14, 22, 911000), lat=53.365108,
                 lon=6.460719, rel_alt=6.0, abs_alt=-122.769, focal_len=24.0,
                 dzoom_ratio=None, **NO_GIMBAL, **NO_DRONE, iso=200.0, shutter=1 / 6400,
                 fnum=1.8)),
        (2, dict(index=2, line=13, frame_count=3, start=0.08, end=0.12,
                 timestamp=when(2026, 5, 27, 13, 14, 22, 991000), lat=53.365109,
                 lon=6.460718, rel_alt=6.0, abs_alt=-122.769, **NO_GIMBAL)),
    ]),
    ("juanirache_TRUNC_matrice_300.srt", "dji-srt-m300", 20, [
        (0, dict(index=0, line=1, frame_count=None, start=0.0, end=1.0,
                 timestamp=when(2022, 6, 21, 16, 6, 17), lat=36.6146, lon=-6.1120,
                 rel_alt=0.3, abs_alt=None, focal_len=None, dzoom_ratio=None, **NO_GIMBAL,
                 **NO_DRONE, iso=None, shutter=None, fnum=None)),
        (6, dict(index=6, line=31, start=6.0, end=7.0, timestamp=when(2022, 6, 21, 16, 6, 23),
                 lat=36.6146, lon=-6.1120, rel_alt=13.7)),
        (19, dict(index=19, line=96, start=19.0, end=20.0,
                  timestamp=when(2022, 6, 21, 16, 6, 36), rel_alt=67.7)),
    ]),
    ("juanirache_TRUNC_mavic_2pro_new.SRT", "dji-srt-brackets", 20, [
        (0, dict(index=0, line=1, frame_count=218, start=0.0, end=0.04,
                 timestamp=when(2019, 9, 27, 10, 28, 8, 438904), lat=-35.080155,
                 lon=-60.286702, rel_alt=None, abs_alt=None, focal_len=28.0, **NO_GIMBAL,
                 iso=110.0, shutter=1 / 1250, fnum=2.8)),
        (1, dict(frame_count=219, start=0.04, end=0.12)),  # frame 221 is missing
        (3, dict(index=3, line=19, frame_count=222, start=0.16, end=0.2,
                 timestamp=when(2019, 9, 27, 10, 28, 8, 598906), lat=-35.080164,
                 lon=-60.286697)),
        (19, dict(index=19, line=115, frame_count=240, start=0.88, end=0.92,
                  timestamp=when(2019, 9, 27, 10, 28, 9, 318904), lat=-35.080227,
                  lon=-60.286662)),
    ]),
    ("juanirache_mavic_air2.srt", "dji-srt-brackets", 25, [
        (0, dict(index=0, line=1, frame_count=1, start=0.0, end=0.016,
                 timestamp=when(2022, 5, 1, 15, 1, 58, 531716), lat=41.420684, lon=2.162162,
                 rel_alt=None, abs_alt=27.3, focal_len=24.0, **NO_GIMBAL, iso=100.0,
                 shutter=1 / 500, fnum=2.8)),
        (24, dict(index=24, line=145, frame_count=25, start=0.4, end=0.416,
                  timestamp=when(2022, 5, 1, 15, 1, 58, 931885), lat=41.420686, lon=2.162162,
                  abs_alt=29.2, focal_len=24.0)),
    ]),
    ("juanirache_p4_rtk.SRT", "dji-srt-p4rtk", 55, [
        (0, dict(index=0, line=1, frame_count=None, start=0.0, end=1.0, timestamp=None,
                 lat=-34.237922, lon=-58.851745, rel_alt=85.8, abs_alt=None, focal_len=None,
                 gimbal_pitch=-24.4, gimbal_roll=0.0, gimbal_yaw=110.4, drone_pitch=2.7,
                 drone_roll=-7.0, drone_yaw=110.1, iso=100.0, shutter=1 / 400, fnum=5.6)),
        (1, dict(lat=-34.237911, lon=-58.851740, rel_alt=85.83, drone_roll=-19.9,
                 gimbal_yaw=110.5)),
        (54, dict(index=54, line=217, start=54.0, end=55.0, lat=-34.232349, lon=-58.849196,
                  rel_alt=85.8, gimbal_pitch=-24.4, gimbal_roll=0.0, gimbal_yaw=111.9,
                  drone_pitch=8.4, drone_roll=-20.1, drone_yaw=109.2)),
    ]),
]


def test_every_shared_sample_is_covered():
    shared = Path("/work/shared/samples/telemetry")
    names = {path.name for path in shared.glob("*")} if shared.is_dir() else set()
    assert names <= {name for name, *_ in REAL}
    for name, *_ in REAL:
        if shared.is_dir():
            assert (DATA / name).read_bytes() == (shared / name).read_bytes()


@pytest.mark.parametrize("name, family, n, expected", REAL, ids=[r[0] for r in REAL])
def test_real_sample(name, family, n, expected):
    track = read_telemetry(DATA / name)
    assert (track.source, track.family, len(track.cues), track.skipped) == (
        str(DATA / name), family, n, ())
    for position, fields in expected:
        check(track.cues[position], **fields)


def test_real_samples_keep_their_encodings():
    assert (DATA / "juanirache_TRUNC_mavic_2pro_new.SRT").read_bytes().startswith(b"\xef\xbb\xbf")
    assert b"\r\n" in (DATA / "juanirache_TRUNC_matrice_300.srt").read_bytes()
    assert "°".encode() in (DATA / "juanirache_p4_rtk.SRT").read_bytes()


# --- families without a real sample (docs/architecture.md §6.5) ----------------------------

LEGACY = """1
00:00:00,000 --> 00:00:01,000
HOME(149.0251,-20.2532) 2017.08.05 14:11:51
GPS(149.0251,-20.2533,16) BAROMETER:1.9
ISO:100 Shutter:60 EV: Fnum:2.2

2
00:00:01,000 --> 00:00:02,000
HOME(149.0251,-20.2532) 2017.08.05 14:11:52
GPS(149.0253,-20.2535,16) BAROMETER:2.6
ISO:100 Shutter:60 EV: Fnum:2.2
"""


def test_legacy_1hz_gps_is_lon_lat_sats():
    track = parse_srt(LEGACY, "mavic_pro.srt")
    assert (track.family, len(track.cues), track.skipped) == ("dji-srt-legacy", 2, ())
    check(track.cues[0], line=1, start=0.0, end=1.0, frame_count=None,
          timestamp=when(2017, 8, 5, 14, 11, 51), lat=-20.2533, lon=149.0251, rel_alt=1.9,
          abs_alt=None, iso=100.0, shutter=1 / 60, fnum=2.2, focal_len=None, **NO_GIMBAL)
    check(track.cues[1], line=7, start=1.0, lat=-20.2535, lon=149.0253, rel_alt=2.6,
          timestamp=when(2017, 8, 5, 14, 11, 52))


def test_legacy_old_firmware_keys_and_unpadded_dates():
    text = ("1\n00:00:00,000 --> 00:00:01,000\nHOME(149.0251,-20.2532) 2017.8.5 9:11:51\n"
            "GPS(149.0251,-20.2533,16) Hb:1.9 Hs:1.9\nISO:100 TV:60 EV: IR:F2.8\n")
    check(parse_srt(text).cues[0], timestamp=when(2017, 8, 5, 9, 11, 51), rel_alt=1.9,
          shutter=1 / 60, fnum=2.8, iso=100.0, lat=-20.2533)


def test_legacy_comma_line_of_the_phantom_4():
    text = ("1\n00:00:00,000 --> 00:00:01,000\nF/2.8, SS 30.15, ISO 260, EV -1.7, "
            "GPS (-121.7458, 48.0771, 17), D 221.21m, H 200.70m, H.S n/a, V.S n/a\n")
    track = parse_srt(text)
    assert (track.family, track.skipped) == ("dji-srt-legacy", ())
    check(track.cues[0], fnum=2.8, shutter=1 / 30.15, iso=260.0, lat=48.0771, lon=-121.7458,
          rel_alt=200.7, abs_alt=None, **NO_GIMBAL, **NO_DRONE)


def test_m300_crlf_is_lat_first_and_a_zero_fix_is_no_position():
    text = ("1\r\n00:00:00,000 --> 00:00:01,000\r\n2022.06.21 16:06:16\r\n"
            "GPS(0.0,0.0,0.0M) BAROMETER:0.0M\r\n\r\n"
            "2\r\n00:00:01,000 --> 00:00:02,000\r\n2022.06.21 16:06:17\r\n"
            "GPS(36.6146,-6.1120,0.0M) BAROMETER:0.3M\r\n\r\n")
    track = parse_srt(text)
    assert (track.family, len(track.cues), track.skipped) == ("dji-srt-m300", 2, ())
    check(track.cues[0], line=1, lat=None, lon=None, rel_alt=0.0,
          timestamp=when(2022, 6, 21, 16, 6, 16))
    check(track.cues[1], line=6, lat=36.6146, lon=-6.1120, rel_alt=0.3, abs_alt=None)


ENTERPRISE = """1
00:00:00,000 --> 00:00:00,033
<font size="28">SrtCnt : 1, DiffTime : 33ms
2023-03-10 09:12:44.215
[iso : 100] [shutter : 1/1000.0] [fnum: 1.0] [focal_len: 58.00] [dzoom: 1.00]
[latitude: 50.123456] [longitude: 8.654321] [rel_alt: 40.162 abs_alt: 97.829]
[drone_speedx: 0.2 drone_speedy: 0.0 drone_speedz: 0.0]
[drone_yaw: -20.4 drone_pitch: 2.4 drone_roll: -2.1]
[gb_yaw: -30.0 gb_pitch: -29.9 gb_roll: 0.0]

0
[dzoom_ratio: 10000, delta:0] [color_md : default]</font>

2
00:00:00,033 --> 00:00:00,066
<font size="28">SrtCnt : 2, DiffTime : 33ms
2023-03-10 09:12:44.248
[iso : 100] [shutter : 1/1000.0] [fnum: 1.0] [focal_len: 58.00]
[latitude: 50.123457] [longitude: 8.654322] [rel_alt: 40.170 abs_alt: 97.837]
[drone_speedx: 0.2 drone_speedy: 0.0 drone_speedz: 0.0]
[drone_yaw: -20.5 drone_pitch: 2.4 drone_roll: -2.1]
[gb_yaw: -30.1 gb_pitch: -30.0 gb_roll: 0.0]

0
[dzoom_ratio: 20000, delta:0] [color_md : default]</font>
"""


def test_enterprise_cue_keeps_its_blank_and_bare_zero_lines():
    track = parse_srt(ENTERPRISE)
    assert (track.family, len(track.cues), track.skipped) == ("dji-srt-brackets", 2, ())
    check(track.cues[0], line=1, frame_count=1, timestamp=when(2023, 3, 10, 9, 12, 44, 215000),
          lat=50.123456, lon=8.654321, rel_alt=40.162, abs_alt=97.829, focal_len=58.0,
          dzoom_ratio=1.0, fnum=1.0, gimbal_yaw=-30.0, gimbal_pitch=-29.9, gimbal_roll=0.0,
          drone_yaw=-20.4, drone_pitch=2.4, drone_roll=-2.1)
    # Only the line after the blank and the `0` says this cue's zoom: 20000 = 2x.
    check(track.cues[1], line=14, frame_count=2, dzoom_ratio=2.0, gimbal_pitch=-30.0,
          start=0.033)


def test_no_timecode_variant_uses_number_then_date():
    text = """1
2017.08.05 14:11:51,393,525,393,525
[latitude : -20.2533] [longtitude : 149.0251] [iso : 100] [shutter : 1/60.0] [ev : 0] [fnum : 220]

2
2017.08.05 14:11:52,426,891,426,891
[latitude : -20.2534] [longtitude : 149.0252] [iso : 100] [shutter : 1/60.0] [ev : 0] [fnum : 220]
"""  # noqa: E501 (verbatim cue lines)
    track = parse_srt(text)
    assert (track.family, len(track.cues), track.skipped) == ("dji-srt-no-timecode", 2, ())
    check(track.cues[0], line=1, start=None, end=None, lat=-20.2533, lon=149.0251,
          timestamp=when(2017, 8, 5, 14, 11, 51, 393525), fnum=2.2, shutter=1 / 60, iso=100.0)
    check(track.cues[1], line=5, lat=-20.2534, timestamp=when(2017, 8, 5, 14, 11, 52, 426891))


def test_embedded_stream_counter_from_zero_and_body_attitude_bracket():
    text = ("1\n00:00:00,000 --> 00:00:00,033\nFrameCnt: 0 2026-08-21 17:38:52.463\n"
            "[focal_len: 24.00] [latitude: 22.543210] [longitude: 113.958765] "
            "[rel_alt: 60.210 abs_alt: 112.004] [gb_yaw: -125.5 gb_pitch: -63.1 gb_roll: 0.0]\n"
            "\n2\n00:00:00,033 --> 00:00:00,066\n<font size=\"28\">FrameCnt : 12, DiffTime : "
            "33ms\n2020-04-18 16:20:31,012,330\n[latitude : -33.8712] [longitude : 151.2093] "
            "[Drone: Yaw:-146.0, Pitch:-0.6, Roll:1.3] [focal_len : 240]</font>\n")
    first, second = parse_srt(text).cues
    check(first, frame_count=0, timestamp=when(2026, 8, 21, 17, 38, 52, 463000),
          rel_alt=60.21, abs_alt=112.004, gimbal_yaw=-125.5, gimbal_pitch=-63.1,
          gimbal_roll=0.0, **NO_DRONE)
    # M2 Enterprise Dual: the `Drone:` bracket is the aircraft body, not the gimbal.
    check(second, frame_count=12, drone_yaw=-146.0, drone_pitch=-0.6, drone_roll=1.3,
          **NO_GIMBAL, focal_len=24.0, timestamp=when(2020, 4, 18, 16, 20, 31, 12330))


def test_decimal_family_with_one_bracket_altitudes_and_commas_inside_brackets():
    text = ("1\n00:00:00,000 --> 00:00:00,020\n<font size=\"28\">FrameCnt: 1, DiffTime: 20ms\n"
            "2021-12-25 12:27:52.373\n[iso: 220] [shutter: 1/8000.0] [fnum: 3.2] [ev: 0] "
            "[ct: 5115] [color_md : default] [focal_len: 24.00] [latitude: 3.41531] "
            "[longitude: -3.37440] [rel_alt: -2.400 abs_alt: 0.401] [shift x: 0.00, y: 0.00] "
            "[pp_target:0.996, -0.004, 0.001, 1.000] </font>\n")
    track = parse_srt(text)
    assert track.skipped == ()
    check(track.cues[0], rel_alt=-2.4, abs_alt=0.401, fnum=3.2, focal_len=24.0,
          shutter=1 / 8000, lat=3.41531, lon=-3.3744, iso=220.0)


def test_bom_and_latin1(tmp_path):
    bom = "\ufeff" + LEGACY
    assert parse_srt(bom).cues[0].line == 1
    p4 = ("1\r\n00:00:00,000 --> 00:00:01,000\r\nF/5.6, SS 400, ISO 100, EV 0, "
          "GPS (-58.851745, -34.237922, 15), H 85.80m, F.PRY (2.7°, -7.0°, 110.1°), "
          "G.PRY (-24.4°, 0.0°, 110.4°)\r\n")
    path = tmp_path / "latin1.SRT"
    path.write_bytes(p4.encode("latin-1"))
    check(read_telemetry(path).cues[0], gimbal_pitch=-24.4, gimbal_yaw=110.4, drone_roll=-7.0)
    path.write_bytes(bom.encode("utf-8"))
    assert read_telemetry(path).cues[1].line == 7


# --- AirData ---------------------------------------------------------------------------

def test_airdata_feet_become_metres_and_times_count_from_the_video_start():
    track = read_telemetry(DATA / "airdata_sample.csv")
    assert (track.family, len(track.cues), track.skipped) == ("airdata-csv", 30, ())
    check(track.cues[0], index=0, line=2, start=-0.7, end=None, frame_count=None,
          timestamp=when(2023, 1, 15, 6, 33, 4), lat=0.29251234, lon=36.89852717,
          rel_alt=120.1 * 0.3048, abs_alt=5960.6 * 0.3048, gimbal_yaw=12.3,
          gimbal_pitch=-45.0, gimbal_roll=0.0, drone_yaw=12.1, drone_pitch=-4.5,
          drone_roll=0.4, focal_len=None, iso=None)
    check(track.cues[7], line=9, start=0.0, timestamp=when(2023, 1, 15, 6, 33, 5),
          gimbal_pitch=-45.7)
    check(track.cues[29], line=31, start=2.2, timestamp=when(2023, 1, 15, 6, 33, 7),
          gimbal_pitch=-47.9, rel_alt=122.9 * 0.3048)


def test_airdata_metric_file_says_the_same_flight():
    feet = read_telemetry(DATA / "airdata_sample.csv")
    metres = read_telemetry(DATA / "airdata_sample_metric.csv")
    assert len(metres.cues) == 30 and metres.skipped == ()
    for a, b in zip(feet.cues, metres.cues, strict=True):
        assert (a.start, a.timestamp, a.lat, a.gimbal_pitch) == (
            b.start, b.timestamp, b.lat, b.gimbal_pitch)
        assert abs(a.rel_alt - b.rel_alt) < 0.1 and abs(a.abs_alt - b.abs_alt) < 0.1
    assert metres.cues[0].gimbal_roll is None  # no gimbal_roll column
    check(metres.cues[0], rel_alt=36.6, abs_alt=1816.8)


def test_airdata_without_isvideo_counts_from_the_first_row_and_reports_bad_rows():
    text = ("time(millisecond),datetime(utc),latitude,longitude,height_above_takeoff(meters)\n"
            "1000,2023-01-15 06:30:01,0.2925,36.8985,30.0\n"
            "1100,2023-01-15 06:30:01,0.2926,36.8985\n"
            "1200,2023-01-15 06:30:01,north,36.8985,30.2\n")
    track = parse_airdata(text, "log.csv")
    assert [cue.start for cue in track.cues] == [0.0, 0.2]
    assert track.cues[1].lat is None and track.cues[1].rel_alt == 30.2
    assert track.skipped == ((3, "4 fields where the header has 5"),
                             (4, "unreadable latitude value 'north'"))
    with pytest.raises(TelemetryError, match=r"line 2: no data row after the header"):
        parse_airdata("time(millisecond),latitude,longitude\n", "log.csv")
    with pytest.raises(TelemetryError, match=r"unknown length unit .*furlongs"):
        parse_airdata("time(millisecond),latitude,height_above_takeoff(furlongs)\n1,2,3\n")


# --- errors and damage -----------------------------------------------------------------

def test_empty_and_garbage_files_fail_in_one_line_naming_the_file(tmp_path):
    empty = tmp_path / "empty.SRT"
    empty.write_bytes(b"")
    with pytest.raises(TelemetryError) as error:
        read_telemetry(empty)
    assert str(error.value) == (f"{empty}: no telemetry cue could be parsed "
                                "(first problem: line 1: the file is empty)")
    garbage = tmp_path / "garbage.SRT"
    garbage.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe lorem ipsum\n" * 20)
    with pytest.raises(TelemetryError) as error:
        read_telemetry(garbage)
    message = str(error.value)
    assert message.startswith(f"{garbage}: no telemetry cue could be parsed (first problem: "
                              "line 1: ")
    assert "\n" not in message
    with pytest.raises(TelemetryError, match="no such file|cannot read"):
        read_telemetry(tmp_path / "missing.SRT")


DAMAGED = """junk before the first cue
1
00:00:00,000 --> 00:00:00,040
<font size="28">FrameCnt: 1, DiffTime: 40ms
2026-05-27 13:14:22.911
[iso: 200] [fnum: 1.8] [focal_len: 24.00] [latitude: 53.365108] [longitude: 6.460719] </font>

2
00:00:0x,040 --> 00:00:00,080
<font size="28">FrameCnt: 2, DiffTime: 40ms
[latitude: 53.365108] [longitude: 6.460719] </font>

3
00:00:00,080 --> 00:00:00,120
<font size="28">FrameCnt: 3, DiffTime: 40ms
@@@@ ~~~~ ####
[iso: 200] [latitude: 53.36x109] [longitude: 6.460718] [rel_alt: 6.000 abs_alt: -122.769]

4
00:00:00,120 --> 00:00:00,160

5
00:00:00,160 --> 00:00:00,200
<font size="28">FrameCnt: 5, DiffTime: 40ms
2026-05-27 13:14:23.071
[latitude: 123.0] [longitude: 6.460718] [rel_alt: 6.000 abs_alt: -122.769]
"""


def test_a_damaged_file_keeps_its_good_cues_and_says_what_it_skipped():
    track = parse_srt(DAMAGED, "damaged.SRT")
    assert [(cue.index, cue.line, cue.frame_count) for cue in track.cues] == [
        (0, 2, 1), (2, 13, 3), (4, 22, 5)]
    assert track.skipped == (
        (1, "outside any cue: 'junk before the first cue'"),
        (9, "unreadable timecode '00:00:0x,040 --> 00:00:00,080'"),
        (16, "unrecognised line '@@@@ ~~~~ ####'"),
        (17, "unreadable latitude value '53.36x109'"),
        (19, "cue has no telemetry value"),
        (26, "unreadable latitude value '123.0'"),
    )
    check(track.cues[1], lat=None, lon=6.460718, rel_alt=6.0, iso=200.0)
    check(track.cues[2], lat=None, lon=6.460718, timestamp=when(2026, 5, 27, 13, 14, 23, 71000))


def test_a_file_whose_cues_are_all_unusable_names_the_first_problem():
    with pytest.raises(TelemetryError, match=r"^x.SRT: no telemetry cue could be parsed "
                       r"\(first problem: line 2: unreadable timecode '00:0:00 --> 1'\)$"):
        parse_srt("1\n00:0:00 --> 1\n[latitude: 1.0]\n", "x.SRT")


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_any_damage_gives_a_track_or_a_telemetry_error(data):
    text = (DATA / "juanirache_TRUNC_mavic_2pro_new.SRT").read_text(encoding="utf-8-sig")
    for _ in range(data.draw(st.integers(1, 8))):
        at = data.draw(st.integers(0, len(text)))
        cut = data.draw(st.integers(0, 40))
        text = text[:at] + data.draw(st.text("0123456789:,.-[]<> \n°Mx", max_size=6)) + text[
            at + cut:]
    try:
        track = parse_srt(text)
    except TelemetryError as error:
        assert "\n" not in str(error)
        return
    assert track.cues and all(cue.start is not None for cue in track.cues)
    assert len(match_frames(track, np.linspace(0, 1, 30))) == 30


def test_rows_follow_the_cue_fields():
    track = parse_srt(LEGACY)
    rows = track.rows()
    assert len(rows) == 2 and tuple(rows[0]) == CUE_FIELDS
    assert rows[0]["lat"] == -20.2533 and rows[0]["timestamp"] == when(2017, 8, 5, 14, 11, 51)


# --- matching frames by time -----------------------------------------------------------

def synthetic(counters: list[int], starts: list[float], last: float) -> TelemetryTrack:
    """Cues as DJI writes them: each lasts until the next starts (a skipped frame lengthens
    the cue before it); the last one ends at ``last``."""
    ends = [*starts[1:], last]
    cues = tuple(Cue(index=i, line=1 + 6 * i, start=s, end=e, frame_count=c, lat=float(c))
                 for i, (c, s, e) in enumerate(zip(counters, starts, ends, strict=True)))
    return TelemetryTrack("synthetic", "dji-srt-brackets", cues)


def counters(matched: list[Cue | None]) -> list[int | None]:
    return [None if cue is None else cue.frame_count for cue in matched]


def test_frames_match_by_time_not_by_counter():
    # Counters start at 218 and skip 221 and 224: indexing by counter would be off by two.
    track = synthetic([218, 219, 220, 222, 223, 225], [0.0, 0.04, 0.08, 0.16, 0.2, 0.28], 0.32)
    times = np.arange(8) * 0.04 + 0.001
    assert counters(match_frames(track, times)) == [218, 219, 220, 220, 222, 223, 223, 225]


def test_real_file_with_a_skipped_frame():
    track = read_telemetry(DATA / "juanirache_TRUNC_mavic_2pro_new.SRT")
    matched = match_frames(track, np.array([0.0, 0.04, 0.08, 0.12, 0.16, 0.9]))
    assert counters(matched) == [218, 219, 219, 220, 222, 240]


def test_tolerance_outside_the_cues():
    track = synthetic([1, 2, 3], [0.0, 0.04, 0.08], 0.12)
    times = np.array([-0.015, -0.03, 0.125, 0.2, np.nan])
    assert counters(match_frames(track, times)) == [1, None, 3, None, None]  # 0.02 default
    assert counters(match_frames(track, times, tolerance=0.2)) == [1, 1, 3, 3, None]
    assert counters(match_frames(track, times, tolerance=0.0)) == [None] * 5


def test_one_hertz_legacy_files():
    track = read_telemetry(DATA / "juanirache_TRUNC_matrice_300.srt")
    times = np.array([0.0, 0.97, 6.5, 19.99, -0.4, -0.6, 20.4, 20.6])
    assert [None if c is None else c.index for c in match_frames(track, times)] == [
        0, 0, 6, 19, 0, None, 19, None]  # half a second either side


def test_flight_logs_and_no_timecode_files_match_their_nearest_record():
    log = read_telemetry(DATA / "airdata_sample.csv")  # 10 Hz, no end times
    times = np.array([-0.7, 0.0, 0.04, 0.06, 2.24, 2.26])
    matched = match_frames(log, times)
    assert [None if c is None else c.line for c in matched] == [2, 9, 9, 10, 31, None]
    text = LEGACY.replace("00:00:00,000 --> 00:00:01,000\n", "").replace(
        "00:00:01,000 --> 00:00:02,000\n", "").replace("HOME(149.0251,-20.2532) ", "")
    track = parse_srt(text)
    assert track.family == "dji-srt-no-timecode"
    assert [c.index for c in match_frames(track, np.array([0.2, 0.8, 1.3]))] == [0, 1, 1]


# --- the simulator's SRT round trip ----------------------------------------------------

def test_simulated_srt_parses_back_to_the_camera():
    scene = build_scene("zebra-herd", 2, frames=40)
    takeoff = float(scene.terrain.height(np.asarray(0.0), np.asarray(0.0)))
    truth = flight_telemetry(scene.flight.eye, scene.flight.gimbal, scene.flight.zoom,
                             scene.flight.times, home=scene.home, takeoff_ground_z=takeoff)
    start = when(2023, 1, 15, 9, 30, 0)
    track = parse_srt(srt_text(truth, scene.fps, start), "video.SRT")
    assert (track.family, len(track.cues), track.skipped) == ("dji-srt-brackets", 40, ())
    cue = {name: np.array([getattr(c, name) for c in track.cues], dtype=float)
           for name in ("start", "lat", "lon", "rel_alt", "abs_alt", "gimbal_yaw",
                        "gimbal_pitch", "gimbal_roll", "focal_len", "dzoom_ratio")}
    frames = np.arange(40)
    assert np.allclose(cue["start"], frames / scene.fps, atol=1e-3)
    assert [c.frame_count for c in track.cues] == list(frames + 1)
    assert np.allclose(cue["lat"], truth.lat, atol=1e-6)
    assert np.allclose(cue["lon"], truth.lon, atol=1e-6)
    assert np.allclose(cue["rel_alt"], scene.flight.eye[:, 2] - takeoff, atol=1e-3)
    assert np.allclose(cue["abs_alt"], scene.flight.eye[:, 2] + scene.home[2], atol=1e-3)
    yaw, pitch, roll = scene.flight.gimbal.T
    assert np.all(np.abs((cue["gimbal_yaw"] - yaw + 180) % 360 - 180) <= 0.05 + 1e-9)
    assert np.all(np.abs(cue["gimbal_pitch"] - pitch) <= 0.05 + 1e-9)
    assert np.all(np.abs(cue["gimbal_roll"] - roll) <= 0.05 + 1e-9)
    assert np.allclose(cue["focal_len"] * cue["dzoom_ratio"], scene.flight.focal_mm, atol=0.24)
    stamps = [(c.timestamp - start).total_seconds() for c in track.cues]
    assert np.allclose(stamps, frames / scene.fps, atol=1e-3)
    # Every frame of the video finds its own cue.
    assert [c.index for c in match_frames(track, scene.flight.times)] == list(frames)
