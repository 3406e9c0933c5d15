"""The simulated SRT looks like a real gimbal-reporting DJI file and says what the camera did."""

from __future__ import annotations

import re
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
from pyproj import Geod

from wildlift.geometry.gravity import cam2enu_rotation
from wildlift.sim import build_scene
from wildlift.sim.telemetry import flight_telemetry, srt_text

DATA = Path(__file__).parents[2] / "data" / "telemetry"
START = datetime(2023, 1, 15, 9, 30, 0)  # noqa: DTZ001 (DJI writes local time)
BRACKET = re.compile(r"\[([^\[\]]*)\]")
PAIR = re.compile(r"([a-z_]+)\s*:\s*(-?[\d.]+)")
GEOD = Geod(ellps="WGS84")


def _cues(text: str) -> list[list[str]]:
    return [block.splitlines() for block in text.strip().split("\n\n")]


def _fields(line: str) -> dict[str, float]:
    out = {}
    for bracket in BRACKET.findall(line):
        for key, value in PAIR.findall(bracket):
            out[key] = float(value)
    return out


@pytest.fixture(scope="module")
def flight():
    scene = build_scene("zebra-herd", 2, frames=40)
    takeoff = float(scene.terrain.height(np.asarray(0.0), np.asarray(0.0)))
    telemetry = flight_telemetry(scene.flight.eye, scene.flight.gimbal, scene.flight.zoom,
                                 scene.flight.times, home=scene.home, takeoff_ground_z=takeoff)
    return scene, takeoff, srt_text(telemetry, scene.fps, START)


def test_cues_have_the_layout_of_a_real_gimbal_file(flight):
    _, _, text = flight
    real = _cues((DATA / "callmarcus_Avata360_clip.SRT").read_text(encoding="utf-8-sig"))
    ours = _cues(text)
    assert len(ours) == 40
    for cue_real, cue_ours in ((real[0], ours[0]), (real[1], ours[17])):
        assert len(cue_ours) == len(cue_real) == 5
        assert cue_ours[0].isdigit()
        timecode = r"\d\d:\d\d:\d\d,\d{3} --> \d\d:\d\d:\d\d,\d{3}"
        assert re.fullmatch(timecode, cue_real[1]) and re.fullmatch(timecode, cue_ours[1])
        header = r'<font size="28">FrameCnt: \d+, DiffTime: \d+ms.*'
        assert re.fullmatch(header, cue_real[2]) and re.fullmatch(header, cue_ours[2])
        stamp = r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\.\d{3}"
        assert re.fullmatch(stamp, cue_real[3]) and re.fullmatch(stamp, cue_ours[3])
        wanted = {"focal_len", "dzoom_ratio", "latitude", "longitude", "rel_alt", "abs_alt",
                  "gb_yaw", "gb_pitch", "gb_roll"}
        assert wanted <= set(_fields(cue_real[4])) and wanted <= set(_fields(cue_ours[4]))


def test_values_are_the_rendered_camera(flight):
    scene, takeoff, text = flight
    lat0, lon0, msl = scene.home
    for i, cue in enumerate(_cues(text)):
        assert int(cue[0]) == i + 1
        assert f"FrameCnt: {i + 1}," in cue[2]
        stamp = datetime.strptime(cue[3], "%Y-%m-%d %H:%M:%S.%f")  # noqa: DTZ007
        assert abs((stamp - START).total_seconds() - i / scene.fps) < 1e-3
        v = _fields(cue[4])
        # The offset from home on the WGS84 ellipsoid, by PROJ's geodesic.
        azimuth, _, distance = GEOD.inv(lon0, lat0, v["longitude"], v["latitude"])
        east = distance * np.sin(np.radians(azimuth))
        north = distance * np.cos(np.radians(azimuth))
        eye = scene.flight.eye[i]
        assert abs(east - eye[0]) < 0.12 and abs(north - eye[1]) < 0.12  # 6 decimals ~ 11 cm
        assert abs(v["rel_alt"] - (eye[2] - takeoff)) < 1e-3
        assert abs(v["abs_alt"] - (eye[2] + msl)) < 1e-3
        yaw, pitch, roll = scene.flight.gimbal[i]
        assert abs((v["gb_yaw"] - yaw + 180) % 360 - 180) <= 0.05 + 1e-9
        assert abs(v["gb_pitch"] - pitch) <= 0.05 + 1e-9
        assert abs(v["gb_roll"] - roll) <= 0.05 + 1e-9
        # The lens is 24 mm; the zoom is digital: effective focal = focal_len x dzoom_ratio.
        assert abs(v["focal_len"] * v["dzoom_ratio"] - scene.flight.focal_mm[i]) < 0.01 * 24


def test_the_papers_ground_normal_is_gravity_in_the_camera(flight):
    scene, _, text = flight
    down_world = np.array([0.0, 0.0, -1.0])
    for i, cue in enumerate(_cues(text)[:10]):
        v = _fields(cue[4])
        p, r = np.radians(v["gb_pitch"]), np.radians(v["gb_roll"])
        n_g = np.array([np.sin(r), np.cos(p) * np.cos(r), -np.sin(p) * np.cos(r)])
        gravity_cam = scene.flight.cam2world[i][:3, :3].T @ down_world
        assert np.degrees(np.arccos(np.clip(n_g @ gravity_cam, -1, 1))) < 0.1


@pytest.mark.parametrize("yaw, pitch, forward", [
    (0.0, 0.0, (0, 1, 0)), (90.0, 0.0, (1, 0, 0)), (0.0, -90.0, (0, 0, -1)),
    (180.0, -45.0, (0, -np.sqrt(0.5), -np.sqrt(0.5))),
])
def test_gimbal_angles_follow_dji_conventions(yaw, pitch, forward):
    R = cam2enu_rotation(yaw, pitch, 0.0)
    assert np.allclose(R[:, 2], forward, atol=1e-12)  # camera z looks along the gimbal
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)


def test_roll_lowers_the_right_side():
    R = cam2enu_rotation(0.0, 0.0, 10.0)
    assert R[2, 0] < 0  # camera x (right) points below the horizon


def test_timestamps_must_be_local_times(flight):
    scene, takeoff, _ = flight
    telemetry = flight_telemetry(scene.flight.eye, scene.flight.gimbal, scene.flight.zoom,
                                 scene.flight.times, home=scene.home, takeoff_ground_z=takeoff)
    with pytest.raises(ValueError, match="local"):
        srt_text(telemetry, scene.fps, datetime.fromisoformat("2023-01-15T09:30:00+03:00"))


@pytest.mark.parametrize("pitch", [-57.0, -30.0, -1.0])
@pytest.mark.parametrize("roll", [-3.0, 1.5, 3.0])
def test_with_roll_the_papers_normal_departs_from_dji_gravity_by_roll_times_1_minus_cos_pitch(
        pitch, roll):
    # DJI composes yaw, pitch, roll (Z-Y-X), which puts gravity at
    # [sin r cos p, cos r cos p, -sin p] in camera axes; the paper's n_g applies roll first.
    p, r = np.radians(pitch), np.radians(roll)
    gravity_cam = cam2enu_rotation(40.0, pitch, roll).T @ np.array([0.0, 0.0, -1.0])
    assert np.allclose(gravity_cam, [np.sin(r) * np.cos(p), np.cos(r) * np.cos(p), -np.sin(p)])
    n_g = np.array([np.sin(r), np.cos(p) * np.cos(r), -np.sin(p) * np.cos(r)])
    angle = np.degrees(np.arccos(np.clip(n_g @ gravity_cam, -1, 1)))
    # To first order in the roll, which is how DJI's gimbals are held (gb_roll ~ 0).
    assert np.isclose(angle, abs(roll) * (1 - np.cos(p)), rtol=0.02, atol=1e-3)
