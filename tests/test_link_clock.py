"""The autopilot clock model (`BootClock`) and the raw pose messages it stamps (`PoseFeed`)."""

from __future__ import annotations

import json
import math
from typing import Literal

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sard.telemetry.buffer import PoseBuffer, euler_deg, quat_from_euler_deg
from sard.telemetry.clock import CONFIRM, BootClock
from sard.telemetry.motion import earth_from_vehicle_frame, turn_rate_dps
from sard.telemetry.raw import PoseFeed, Raw, Stamper, gimbal_device, gimbal_frame, parse

MS = 1e-3 + 1e-9
"""time_boot_ms is whole milliseconds (a floor), plus the float error of seconds near 1000 s:
the fresh-clone run's hypothesis found a sample mapped 1.00000000009 ms early."""

delays = st.lists(st.floats(0.0, 0.5), min_size=2, max_size=200)


def _run(
    clock: BootClock, ds: list[float], *, offset: float, period: float = 0.05, skew: float = 0.0
) -> list[tuple[float, float, float]]:
    """(true monotonic time, arrival, mapped) per sample: a sample taken at true time t on the
    companion's clock has boot time (t − offset)·(1 + skew) in whole ms, arrives at t + delay."""
    out = []
    for i, d in enumerate(ds):
        t = 1000.0 + i * period
        boot_ms = math.floor((t - offset) * (1 + skew) * 1000)
        out.append((t, t + d, clock.observe(boot_ms, t + d)))
    return out


@given(delays, st.floats(-900.0, 900.0))
def test_a_mapped_time_is_never_after_its_arrival_nor_before_its_sample(
    ds: list[float], offset: float
) -> None:
    for true, arrival, mapped in _run(BootClock(), ds, offset=offset):
        assert mapped <= arrival + 1e-9
        assert mapped >= true - MS  # a delay is never negative: never earlier than the truth
        # (but for time_boot_ms's whole milliseconds)


@given(delays, st.floats(-900.0, 900.0))
def test_the_error_is_the_least_delay_seen_so_far(ds: list[float], offset: float) -> None:
    """Within the window the minimum filter alone (no step confirmation) is late by exactly
    the smallest delay so far."""
    clock = BootClock(window_s=1e6, step_s=math.inf)
    for i, (true, _arrival, mapped) in enumerate(_run(clock, ds, offset=offset)):
        assert math.isclose(mapped - true, min(ds[: i + 1]), abs_tol=2e-3)  # ms quantisation


@given(
    st.floats(0.0, 0.2),
    st.floats(0.11, 1.9),
    st.integers(1, 40),
    st.floats(-900.0, 900.0),
)
def test_one_timestamp_ahead_of_the_truth_moves_no_other_sample(
    delay: float, ahead: float, at: int, offset: float
) -> None:
    """A single sample whose time_boot_ms runs ``ahead`` s early (a bug, a mangled message with
    a valid CRC) would drag the minimum down and every later pose into the past; it is stamped
    on its arrival instead, and the others keep their own time."""
    clock = BootClock()
    for i in range(60):
        t = 1000.0 + i * 0.05
        boot_ms = math.floor((t - offset + (ahead if i == at else 0.0)) * 1000)
        mapped = clock.observe(boot_ms, t + delay)
        if i == at:
            assert mapped == t + delay  # its arrival
        else:
            assert math.isclose(mapped - t, delay, abs_tol=2e-3)
    assert clock.suspect == 1


@given(st.floats(0.15, 0.5), st.floats(-900.0, 900.0))
def test_a_real_step_down_is_taken_once_confirmed(slow: float, offset: float) -> None:
    """The link's queue drains: from sample 20 on, every other sample is quicker by ``slow``.
    Once `CONFIRM` quick samples agree the clock follows them, so the slow ones after that map
    to their own time (the old minimum would leave them ``slow`` late); never before the truth."""
    clock = BootClock()
    errors = []
    for i in range(60):
        t = 1000.0 + i * 0.05
        delay = slow if i < 20 or i % 2 else 0.0
        mapped = clock.observe(math.floor((t - offset) * 1000), t + delay)
        assert mapped >= t - MS
        errors.append(mapped - t)
    confirmed = 20 + 2 * (CONFIRM - 1)  # the CONFIRM-th quick sample
    assert all(math.isclose(e, 0.0, abs_tol=2e-3) for e in errors[confirmed:])
    assert clock.suspect == CONFIRM - 1


@given(st.lists(st.floats(0.0, 0.3), min_size=50, max_size=300), st.floats(-1e-4, 1e-4))
def test_drift_costs_at_most_window_times_skew(ds: list[float], skew: float) -> None:
    ds[::10] = [0.0] * len(ds[::10])  # a quick sample now and then, as on any real link
    clock = BootClock(window_s=5.0)
    for true, _arrival, mapped in _run(clock, ds, offset=50.0, skew=skew, period=0.1):
        assert abs(mapped - true) <= 5.0 * abs(skew) + 2e-3  # window × skew, ms quantisation


@given(st.floats(5.0, 3600.0), st.floats(0.0, 0.2), st.floats(1.0, 30.0))
def test_a_reboot_starts_afresh(uptime: float, delay: float, downtime: float) -> None:
    clock = BootClock()
    clock.observe(round(uptime * 1000), 2000.0)  # old boot: offset 2000 − uptime
    t_new = 2000.0 + downtime
    mapped = clock.observe(500, t_new + delay)  # the new boot's 0.5 s, sampled at t_new
    assert clock.reboots == 1
    assert math.isclose(mapped, t_new + delay)  # its own arrival: the only sample of this boot
    later = clock.observe(1500, t_new + 1.0)  # 1 s later, no delay
    assert math.isclose(later, t_new + 1.0, abs_tol=1e-9)


def test_a_reordered_datagram_is_no_reboot() -> None:
    clock = BootClock()
    clock.observe(10_000, 100.0)
    clock.observe(9_950, 100.02)
    assert clock.reboots == 0


def test_bad_input_is_its_arrival() -> None:
    clock = BootClock()
    assert clock.observe(-1, 5.0) == 5.0
    assert clock.observe(1 << 40, 5.0) == 5.0
    assert clock.offset_s is None


# --------------------------------------------------------------------------- raw messages
def _raw(name: str, comp: int = 1, **fields: object) -> Raw:
    raw = parse(name, 1, comp, json.dumps(fields))
    assert raw is not None
    return raw


def test_gimbal_frame_follows_the_flags_and_the_old_yaw_lock_rule() -> None:
    assert gimbal_frame(32) == "vehicle"
    assert gimbal_frame(64) == "earth"
    assert gimbal_frame(16) == "earth"  # neither frame flag: YAW_LOCK = earth
    assert gimbal_frame(4 | 8) == "vehicle"


def test_a_gimbal_device_reporting_id_0_is_its_component() -> None:
    r = gimbal_device(_raw("GIMBAL_DEVICE_ATTITUDE_STATUS", comp=154, q=[1, 0, 0, 0], flags=64,
                           gimbal_device_id=0))  # fmt: skip
    assert r is not None and r.gimbal == 154 and r.frame == "earth"


def test_unreadable_messages_are_refused() -> None:
    assert parse("GLOBAL_POSITION_INT", 1, 1, "[1, 2]") is None
    assert parse("GLOBAL_POSITION_INT", 1, 1, "{") is None
    feed = PoseFeed(PoseBuffer(), Stamper(), None)
    assert not feed.take(_raw("GLOBAL_POSITION_INT", lat="x"), 1.0)
    assert not feed.take(_raw("GIMBAL_DEVICE_ATTITUDE_STATUS", q=[1, 0], flags=0), 1.0)
    assert feed.buffer.position.rejected == 1 and feed.buffer.gimbal.rejected == 1


def test_a_clock_that_stands_still_falls_back_to_arrival_stamps() -> None:
    """A gimbal that always reports time_boot_ms 0 would map every sample to the first one's
    arrival: beyond a second behind, its samples are stamped on arrival, counted."""
    stamper = Stamper()
    raw = _raw("GIMBAL_DEVICE_ATTITUDE_STATUS", comp=154, q=[1, 0, 0, 0], flags=64,
               time_boot_ms=0)  # fmt: skip
    stamps = [stamper.stamp(raw, 100.0 + 0.1 * i) for i in range(30)]
    assert stamps[5] == 100.0  # still believed: 0.5 s behind could be a late link
    assert stamps[-1] == pytest.approx(102.9) and stamper.unaligned == 19


def _gimbal(t_ms: int, device: int, yaw_rel_deg: float) -> Raw:
    q = quat_from_euler_deg(yaw_rel_deg, -45.0, 0.0)
    return _raw("GIMBAL_DEVICE_ATTITUDE_STATUS", q=list(q), flags=32, gimbal_device_id=device,
                time_boot_ms=t_ms)  # fmt: skip


def _attitude(t_ms: int, yaw_deg: float) -> Raw:
    q = quat_from_euler_deg(yaw_deg, 0.0, 0.0)
    return _raw("ATTITUDE_QUATERNION", q1=q[0], q2=q[1], q3=q[2], q4=q[3], time_boot_ms=t_ms)


def _position(t_ms: int) -> Raw:
    return _raw("GLOBAL_POSITION_INT", lat=473977420, lon=85455940, relative_alt=50000,
                alt=538000, time_boot_ms=t_ms)  # fmt: skip


def _gps(buffer: PoseBuffer, t: float) -> None:
    from sard.telemetry.buffer import GpsSample

    buffer.add_gps(t, GpsSample(3, 12))


def test_a_vehicle_frame_gimbal_takes_the_heading_at_its_own_time_through_a_delayed_link() -> None:
    """A 90°/s turn; every message is 0.3 s late, one by only 0.01 s. With the autopilot's time
    the camera's bearing at t is heading(t) + 20°; stamped on arrival it lags by 27°."""
    results = {}
    modes: tuple[Literal["autopilot", "arrival"], ...] = ("autopilot", "arrival")
    for mode in modes:
        feed = PoseFeed(PoseBuffer(require_gimbal=True), Stamper(mode), None)
        for i in range(40):
            boot_ms = 10_000 + i * 50
            t = 500.0 + i * 0.05  # the true monotonic time of the sample
            late = 0.01 if i == 0 else 0.3
            yaw = (90.0 * i * 0.05) % 360
            for raw in (_position(boot_ms), _attitude(boot_ms, yaw), _gimbal(boot_ms, 1, 20.0)):
                assert feed.take(raw, t + late)
            _gps(feed.buffer, t + late)
            feed.take(_gimbal(boot_ms, 2, -60.0), t + late)  # another gimbal: ignored
        t_frame = 500.0 + 30 * 0.05
        pose = feed.buffer.pose_at(t_frame)
        assert pose.gimbal_yaw_deg is not None
        truth = (90.0 * 30 * 0.05 + 20.0) % 360
        results[mode] = abs((pose.gimbal_yaw_deg - truth + 180) % 360 - 180)
        assert feed.gimbal_id == 1 and feed.ignored == 40
        assert math.isclose(pose.turn_rate_dps, 90.0, rel_tol=0.05) or mode == "arrival"
    assert results["autopilot"] < 1.0  # 0.01 s of least delay × 90°/s
    assert results["arrival"] > 25.0  # 0.3 s × 90°/s


def test_mount_orientation_feeds_the_gimbal_only_without_gimbal_v2() -> None:
    feed = PoseFeed(PoseBuffer(), Stamper(), None)
    assert feed.take(_raw("MOUNT_ORIENTATION", roll=0.0, pitch=-90.0, yaw=10.0,
                          time_boot_ms=1000), 10.0)  # fmt: skip
    assert len(feed.buffer.gimbal) == 1
    feed.gimbal_id = None
    assert feed.take(_gimbal(1100, 1, 0.0), 10.1)
    assert feed.take(_raw("MOUNT_ORIENTATION", roll=0.0, pitch=-90.0, yaw=10.0,
                          time_boot_ms=1200), 10.2)  # fmt: skip
    assert len(feed.buffer.gimbal) == 2  # the v1 report after a v2 one is not used


@given(st.floats(0, 359), st.floats(-180, 180), st.floats(-89, 0))
def test_vehicle_frame_composition_adds_the_heading(
    heading: float, rel: float, pitch: float
) -> None:
    vehicle = quat_from_euler_deg(heading, 5.0, -3.0)  # the vehicle's tilt does not matter
    earth = earth_from_vehicle_frame(vehicle, quat_from_euler_deg(rel, pitch, 0.0))
    yaw, p, _ = euler_deg(earth)
    assert abs((yaw - (heading + rel) + 180) % 360 - 180) < 1e-6 or pitch < -88.9
    assert math.isclose(p, pitch, abs_tol=1e-6)


@given(st.floats(-90, 90), st.floats(0.05, 1.0))
def test_turn_rate_about_down_also_looking_straight_down(rate: float, dt: float) -> None:
    a = quat_from_euler_deg(10.0, -90.0, 0.0)
    b = quat_from_euler_deg(10.0 + rate * dt, -90.0, 0.0)
    assert math.isclose(turn_rate_dps(a, b, dt), rate, abs_tol=1e-6)
