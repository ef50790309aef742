"""DJI .SRT and CSV/JSONL telemetry: a real Air 3S file (tests/data/dji/), other models' variants, bad lines."""

# ruff: noqa: E501  (the SRT fixtures keep DJI's own long lines verbatim)

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from data_support import DJI_SRT

from sard.errors import InputError
from sard.replay import limits
from sard.replay.srt import parse_srt_text, read_srt
from sard.replay.telemetry import read_flight_log


def test_the_real_air3s_file() -> None:
    log = read_srt(DJI_SRT)
    assert log.warnings == []
    assert len(log.samples) == 450
    first, last = log.samples[0], log.samples[-1]
    assert (first.t_start, first.t_end) == (0.0, 0.033)
    assert first.frame == 1 and last.frame == 450
    assert (first.lat_deg, first.lon_deg) == (50.294238, 18.673287)
    assert first.rel_alt_m == 15.0 and first.abs_alt_m == 299.112
    assert first.heading_deg == 332.51
    assert math.isnan(first.gimbal_pitch_deg)  # this model writes no gimbal angles
    assert first.timestamp is not None and first.timestamp.isoformat() == "2025-05-24T14:30:44"
    assert last.t_end == pytest.approx(14.99)
    flight = read_flight_log(DJI_SRT)
    assert flight.kind == "srt" and flight.t_end == pytest.approx(14.99)
    mid = flight.at(7.5)
    assert mid is not None and 50.29 < mid.lat_deg < 50.30


MAVIC2 = """1
00:00:00,000 --> 00:00:00,033
<font size="36">SrtCnt : 1, DiffTime : 33ms
2019-01-12 14:42:46,208,711
[iso : 100] [shutter : 1/200.0] [fnum : 280] [ev : 0] [ct : 5500] [color_md : default] [focal_len : 280] [latitude : 35.2212] [longtitude : -111.6344] [altitude: 2213.424000] </font>

2
00:00:00,033 --> 00:00:00,066
<font size="36">SrtCnt : 2, DiffTime : 33ms
2019-01-12 14:42:46,241,711
[iso : 100] [shutter : 1/200.0] [fnum : 280] [ev : 0] [latitude : 35.2213] [longtitude : -111.6345] [altitude: 2213.5] </font>
"""

PHANTOM = """1
00:00:00,000 --> 00:00:01,000
HOME(149.0251,-20.2532) 2017.08.05 14:11:51
GPS(149.0251,-20.2533,16) BAROMETER:1.9
ISO:100 Shutter:60 EV: Fnum:F2.2

2
00:00:01,000 --> 00:00:02,000
HOME(149.0251,-20.2532) 2017.08.05 14:11:52
GPS (149.0252, -20.2534, 16) BAROMETER:3.4
ISO:100 Shutter:60 EV: Fnum:F2.2
"""

MINI2 = """1
00:00:00,000 --> 00:00:00,033
F/2.8, SS 1000, ISO 100, EV 0, DZOOM 1.000, GPS (16.3270, 48.1921, 19), D 12.34m, H 20.50m, H.S 0.00m/s, V.S 0.00m/s
"""

M3E = """1
00:00:00,000 --> 00:00:00,033
<font size="28">FrameCnt: 1, DiffTime: 33ms
2023-09-20 10:11:12.123
[iso: 100] [shutter: 1/1000.0] [fnum: 2.8] [ev: 0] [color_md: default] [focal_len: 24.00] [dzoom_ratio: 10000, delta:0],[latitude: 22.1234567] [longitude: 113.9876543] [rel_alt: 80.100 abs_alt: 120.322] [drone_speedx: 0.0 drone_speedy: 0.0 drone_speedz: 0.0] [drone_yaw: -91.3 drone_pitch: 1.2 drone_roll: -0.4] [gb_yaw: -90.8 gb_pitch: -45.1 gb_roll: 0.0] </font>
"""


def test_mavic2_spaces_tags_and_amsl_altitude() -> None:
    log = parse_srt_text(MAVIC2, "m2.srt")
    assert log.warnings == []
    a, b = log.samples
    assert (a.lat_deg, a.lon_deg, a.abs_alt_m, a.frame) == (35.2212, -111.6344, 2213.424, 1)
    assert math.isnan(a.rel_alt_m)
    assert a.focal_len == 280.0
    assert a.timestamp is not None and a.timestamp.microsecond == 208000
    assert b.t_start == 0.033


def test_old_phantom_gps_lon_lat_and_barometer() -> None:
    log = parse_srt_text(PHANTOM, "p4.srt")
    assert log.warnings == []
    a, b = log.samples
    assert (a.lat_deg, a.lon_deg, a.rel_alt_m) == (-20.2533, 149.0251, 1.9)
    assert (b.lat_deg, b.lon_deg, b.rel_alt_m) == (-20.2534, 149.0252, 3.4)
    assert (a.t_start, a.t_end) == (0.0, 1.0)
    assert a.timestamp is not None and a.timestamp.day == 5


def test_mini2_one_line_style() -> None:
    (s,) = parse_srt_text(MINI2, "mini2.srt").samples
    assert (s.lat_deg, s.lon_deg, s.rel_alt_m) == (48.1921, 16.327, 20.5)


def test_enterprise_gimbal_and_attitude() -> None:
    (s,) = parse_srt_text(M3E, "m3e.srt").samples
    assert (s.lat_deg, s.lon_deg) == (22.1234567, 113.9876543)
    assert (s.gimbal_yaw_deg, s.gimbal_pitch_deg, s.gimbal_roll_deg) == (-90.8, -45.1, 0.0)
    assert (s.heading_deg, s.pitch_deg, s.roll_deg) == (-91.3, 1.2, -0.4)
    assert (s.rel_alt_m, s.abs_alt_m, s.dzoom_ratio) == (80.1, 120.322, 10000.0)


def test_bad_cues_are_reported_with_their_line_and_skipped(tmp_path: Path) -> None:
    good = M3E.split("\n", 1)[1]  # timecode onwards
    text = (
        "1\n" + good + "\n"
        "2\nnot a timecode\n[latitude: 1] [longitude: 2]\n\n"
        "3\n00:00:00,066 --> 00:00:00,099\n[latitude: 22.1] [longitude: abc]\n\n"
        "4\n00:00:00,099 --> 00:00:00,132\n[latitude: 0.0] [longitude: 0.0] [rel_alt: 5]\n\n"
        "5\n00:00:00,132 --> 00:00:00,165\n[iso: 100]\n\n"
        "6\n00:00:00,165 --> 00:00:00,198\n[latitude: 22.2] [longitude: 113.9] [rel_alt: 80]\n"
    )
    path = tmp_path / "mixed.SRT"
    path.write_text(text)
    log = read_srt(path)
    assert [s.line for s in log.samples] == [2, 24]
    assert log.warnings == [
        f"{path}:8: no timecode 'HH:MM:SS,mmm --> HH:MM:SS,mmm'",
        f"{path}:12: longitude: not a number: 'abc'",
        f"{path}:16: position 0, 0 (no GPS fix)",
        f"{path}:20: no latitude/longitude",
    ]


def test_unusable_files_are_input_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cannot read SRT"):
        read_srt(tmp_path / "absent.SRT")
    empty = tmp_path / "empty.SRT"
    empty.write_text("1\n00:00:00,000 --> 00:00:00,033\n[iso: 100]\n")
    with pytest.raises(InputError, match=r"no usable telemetry cue.*empty.SRT:2"):
        read_srt(empty)
    binary = tmp_path / "video.SRT"
    binary.write_bytes(b"\x00\x01\x02ftypisom" * 10)
    with pytest.raises(InputError, match="binary"):
        read_srt(binary)


def test_csv_and_jsonl_logs_interpolate(tmp_path: Path) -> None:
    csv_path = tmp_path / "log.csv"
    csv_path.write_text(
        "t,lat,lon,alt_m,yaw_deg,gimbal_pitch_deg\n"
        "0.0,50.0,18.0,20,350,-45\n"
        "1.0,50.0001,18.0001,22,10,-45\n"
        "x,50,18,20,0,-45\n"
        "2.0,50.0002,18.0002,,30,\n"
    )
    log = read_flight_log(csv_path)
    assert log.kind == "csv" and len(log.samples) == 3
    assert log.warnings == [f"{csv_path}:4: t: not a number: 'x'"]
    mid = log.at(0.5)
    assert mid is not None
    assert mid.lat_deg == pytest.approx(50.00005) and mid.alt_m == pytest.approx(21.0)
    assert mid.yaw_deg % 360 == pytest.approx(0.0, abs=1e-9)  # 350 → 10 across north
    assert log.at(-0.1) is None and log.at(3.5) is None
    assert log.t_end == pytest.approx(3.0)  # last sample + the typical spacing
    jl = tmp_path / "log.jsonl"
    rows = [{"t": 0, "lat": 1.0, "lon": 2.0, "alt_m": 10}, "oops", {"t": 1, "lat": 1.0}]
    jl.write_text("\n".join(json.dumps(r) for r in rows) + "\n{broken\n")
    log2 = read_flight_log(jl)
    assert len(log2.samples) == 1
    assert [w.split(": ", 1)[1] for w in log2.warnings] == [
        "not a JSON object", "not JSON: Expecting property name enclosed in double quotes",
        "missing lon",
    ]  # fmt: skip
    (tmp_path / "log.txt").write_text("t\n")
    with pytest.raises(InputError, match="unknown telemetry format"):
        read_flight_log(tmp_path / "log.txt")


def test_zoom_from_focal_length_and_digital_zoom(tmp_path: Path) -> None:
    """The configured FOV holds at the first focal_len; changes and dzoom_ratio scale it."""
    path = tmp_path / "zoom.csv"
    path.write_text(
        "t,lat,lon,focal_len,dzoom_ratio\n"
        "0.0,50.0,18.0,24,1.0\n"
        "1.0,50.0,18.0,48,1.0\n"
        "2.0,50.0,18.0,48,1.5\n"
        "3.0,50.0,18.0,,\n"
        "4.0,50.0,18.0,48,20000\n"  # DJI Mini 2's fixed point: 20000 = 2×
    )
    log = read_flight_log(path)
    zooms = [log.zoom(s) for s in log.samples]
    assert zooms == pytest.approx([1.0, 2.0, 3.0, 1.0, 4.0])
    step = log.at(0.9)  # zoom steps with the cue, it is not blended between cues
    assert step is not None and log.zoom(step) == pytest.approx(1.0)
    plain = tmp_path / "plain.csv"
    plain.write_text("t,lat,lon,dzoom_ratio\n0,50,18,0\n1,50,18,-2\n")
    assert {read_flight_log(plain).zoom(s) for s in read_flight_log(plain).samples} == {1.0}


# -- issue 17 item 13: telemetry files from outside are bounded --------------------------------


def _cue(n: int, extra: str = "") -> str:
    return (
        f"{n}\n00:00:{n:02d},000 --> 00:00:{n:02d},500\n"
        f"[latitude: 50.29] [longitude: 18.67] [rel_alt: 15.0 abs_alt: 299.1] {extra}\n\n"
    )


def test_impossible_values_are_bad_cues_not_internal_errors(tmp_path: Path) -> None:
    path = tmp_path / "odd.SRT"
    path.write_text(
        _cue(1) + _cue(2, "[dzoom_ratio: 1e300]") + _cue(3).replace("15.0", "1e308")
        + _cue(4, "[drone_heading: 99999]") + _cue(5)
    )  # fmt: skip
    log = read_srt(path)
    assert [s.t_start for s in log.samples] == [1.0, 5.0]
    assert [w.split(": ", 1)[1] for w in log.warnings] == [
        "dzoom_ratio 1e+300 outside [-1e+06, 1e+06]",
        "rel_alt 1e+308 outside [-1000, 20000]",
        "drone_heading 99999 outside [-720, 720]",
    ]
    csv_log = tmp_path / "odd.csv"
    csv_log.write_text("t,lat,lon,alt_m\n0,50.29,18.67,15\n1,50.29,18.67,1e308\n")
    flight = read_flight_log(csv_log)
    assert len(flight.samples) == 1 and "alt_m 1e+308 outside" in flight.warnings[0]


def test_oversized_files_long_lines_and_deep_json_are_refused_in_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    huge = tmp_path / "huge.SRT"
    with huge.open("wb") as fh:  # sparse: 65 MiB on paper, nothing on disk
        fh.truncate(65 * 2**20)
    with pytest.raises(InputError, match=r"65 MiB is larger than a telemetry log can be"):
        read_srt(huge)
    long_line = tmp_path / "long.SRT"
    long_line.write_text(_cue(1, "x" * 5000) + _cue(2))
    log = read_srt(long_line)
    assert len(log.samples) == 1 and "longer than 4096 characters" in log.warnings[0]
    deep = tmp_path / "deep.jsonl"
    nested = "[" * 2000 + "]" * 2000
    deep.write_text('{"t": 0, "lat": 50.29, "lon": 18.67}\n' + nested + "\n" + "[" * 100_000 + "\n")
    flight = read_flight_log(deep)
    assert len(flight.samples) == 1
    assert [w.split(": ", 1)[1] for w in flight.warnings] == [
        "JSON nested too deep",
        "a line longer than 4096 characters",
    ]
    monkeypatch.setattr(limits, "MAX_ROWS", 3)
    many = tmp_path / "many.SRT"
    many.write_text("".join(_cue(n) for n in range(1, 6)))
    with pytest.raises(InputError, match="more than 3 telemetry rows"):
        read_srt(many)
