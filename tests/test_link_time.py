"""Time alignment, live: the fake autopilot (ArduPilot profile: the gimbal in the vehicle frame)
flies a tight orbit and sends every message 20–320 ms late; sard's fix of pixels across the
frame is compared with the fix the true pose at the same moment gives, once with the
autopilot's time (`timestamps = "autopilot"`) and once with arrival stamps."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Iterator
from typing import Literal

import numpy as np
import pytest
from link_support import pose_refused

from sard.config import SardConfig
from sard.config.link import TelemetryConfig
from sard.geo.engine import Geolocator
from sard.service.poses import camera_pose
from sard.telemetry import PoseUnavailable, TelemetryHub
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.scenario import Flight, Scenario

pytestmark = pytest.mark.e2e

TURN = Scenario(
    name="turn",
    arm_at_s=0.0,
    flight=Flight(pattern="orbit", altitude_m=30.0, speed_m_s=10.0, radius_m=20.0),
)
"""10 m/s around 20 m: a 29°/s turn, the camera on the centre."""
PIXELS = ((200.0, 200.0), (1720.0, 200.0), (200.0, 880.0), (1720.0, 880.0), (960.0, 540.0))
DELAY_S, JITTER_S = 0.02, 0.3
SAMPLES = 25


@pytest.fixture(name="fake")
def fake_() -> Iterator[FakeAutopilot]:
    url = f"udpout://127.0.0.1:{free_udp_port()}"
    with FakeAutopilot(url, scenario=TURN, profile="ardupilot", boot_offset_s=412.0) as fake:
        fake.link_delay_s, fake.link_jitter_s = DELAY_S, JITTER_S
        yield fake


def _error_m(geo: Geolocator, hub: TelemetryHub, fake: FakeAutopilot, t: float) -> float:
    """Mean distance (m) over `PIXELS` between sard's fix at ``t`` and the true pose's."""
    pose = camera_pose(hub.pose_at(t), geo)
    truth = fake.true_pose(t)
    true_o = geo.orientation_from_angles(
        truth.gimbal_yaw_deg, gimbal_pitch_deg=truth.gimbal_pitch_deg
    )
    u, v = np.array(PIXELS).T
    ours = geo.fix_pixels(
        pose.lat_deg, pose.lon_deg, pose.alt_m, u, v, orientation=pose.orientation
    )
    true = geo.fix_pixels(truth.lat_deg, truth.lon_deg, truth.alt_rel_m, u, v, orientation=true_o)
    assert ours.ok.all() and true.ok.all()
    north = (ours.est_lat - true.est_lat) * 111_320.0
    east = (ours.est_lon - true.est_lon) * 111_320.0 * math.cos(math.radians(truth.lat_deg))
    return float(np.mean(np.hypot(north, east)))


async def _measure(
    fake: FakeAutopilot, timestamps: Literal["autopilot", "arrival"]
) -> tuple[float, float, float]:
    """(mean, max fix error in m, turn rate in deg/s) over `SAMPLES` moments 0.1 s apart."""
    cfg = TelemetryConfig(connect=f"udpin://127.0.0.1:{fake.port}", timestamps=timestamps)
    geo = Geolocator.from_config(SardConfig().geo, SardConfig().camera)
    errors, rates = [], []
    async with TelemetryHub(cfg) as hub:
        await hub.wait_connected(timeout_s=8.0)

        def settled() -> bool:
            s = hub.state()
            return s.healthy and s.in_air is True and s.streams["attitude"].rate_hz > 10

        await wait_for(settled, 15.0, "a healthy link with the quaternion asked for")
        await asyncio.sleep(1.0)  # a second of samples: the clock has seen a quick one
        for _ in range(SAMPLES):
            t = time.monotonic() - 0.6  # inside the buffer in both modes
            try:
                errors.append(_error_m(geo, hub, fake, t))
                pose = hub.pose_at(t)
                rates.append(pose.turn_rate_dps)
                if timestamps == "autopilot":  # (on arrival stamps the jitter spoils it)
                    speed = math.hypot(*pose.velocity_ne)
                    clock = hub.feed.stamper.clocks[(1, 1)]
                    assert speed == pytest.approx(TURN.flight.speed_m_s, rel=0.2), (
                        f"speed {speed:.2f} m/s at {t:.3f}, clock {clock.samples} samples, "
                        f"offset {clock.offset_s}"
                    )
            except PoseUnavailable:
                pass
            await asyncio.sleep(0.1)
        clocks = hub.state().clocks
        if timestamps == "autopilot":  # the fake booted 412 s before its scenario
            assert list(clocks) == ["1/1"]
            assert abs(clocks["1/1"] - (fake.t0 - 412.0)) < DELAY_S + 0.05
        else:
            assert clocks == {}
        assert hub.state().unaligned == 0
    assert len(errors) >= SAMPLES - 3
    return float(np.mean(errors)), float(np.max(errors)), float(np.median(rates))


async def test_the_fix_is_better_with_the_autopilots_time_in_a_turn_over_a_late_link(
    fake: FakeAutopilot, record_property: Callable[[str, object], None]
) -> None:
    aligned, aligned_max, rate = await _measure(fake, "autopilot")
    arrival, arrival_max, _ = await _measure(fake, "arrival")
    await asyncio.get_running_loop().shutdown_default_executor()  # the suite's thread check
    numbers = f"aligned {aligned:.2f} m (max {aligned_max:.2f}), arrival {arrival:.2f} m " \
        f"(max {arrival_max:.2f}), turn {rate:.1f} deg/s"  # fmt: skip
    # measured here: aligned 0.24 m (max 0.32), arrival 2.31 m (max 3.80), turn 28.6 deg/s
    for name, value in (("aligned_m", aligned), ("arrival_m", arrival), ("turn_dps", rate)):
        record_property(name, round(value, 3))
    assert 25.0 < rate < 33.0, numbers  # the orbit's 28.6°/s, measured by the pose
    assert aligned < 0.4 * arrival, numbers
    assert aligned < 0.6, numbers


@pytest.fixture
def fake_v1() -> Iterator[FakeAutopilot]:
    with FakeAutopilot(f"udpout://127.0.0.1:{free_udp_port()}", scenario=TURN,
                       gimbal_v1=True) as fake:  # fmt: skip
        yield fake


def _hub_for(fake: FakeAutopilot, gimbal_id: int | None) -> TelemetryHub:
    return TelemetryHub(
        TelemetryConfig(connect=f"udpin://127.0.0.1:{fake.port}", gimbal_id=gimbal_id)
    )


async def test_a_gimbal_v1_setup_reports_through_mount_orientation(fake_v1: FakeAutopilot) -> None:
    """PX4's old vmount sends MOUNT_ORIENTATION (yaw from the nose) and no gimbal v2 message:
    the pose's gimbal comes from it, composed with the heading at the sample's time."""
    async with _hub_for(fake_v1, None) as hub:
        await hub.wait_connected(timeout_s=8.0)
        await wait_for(
            lambda: hub.pose_at(time.monotonic() - 0.3).age_s < 0.06,  # between two samples
            8.0,
            "an interpolated pose",
            retry_on=(PoseUnavailable,),
        )
        t = time.monotonic() - 0.3
        pose, truth = hub.pose_at(t), fake_v1.true_pose(t)
        assert hub.feed.gimbal_id == 1 and not hub.feed.gimbal_v2  # the autopilot's component
        assert pose.gimbal_yaw_deg is not None and pose.gimbal_pitch_deg is not None
        assert abs((pose.gimbal_yaw_deg - truth.gimbal_yaw_deg + 180) % 360 - 180) < 2.0
        assert abs(pose.gimbal_pitch_deg - truth.gimbal_pitch_deg) < 1.0
    await asyncio.get_running_loop().shutdown_default_executor()


async def test_a_configured_gimbal_id_ignores_the_others(fake_v1: FakeAutopilot) -> None:
    async with _hub_for(fake_v1, 7) as hub:
        await hub.wait_connected(timeout_s=8.0)
        await wait_for(lambda: hub.feed.ignored > 10, 8.0, "gimbal reports of gimbal 1")
        await wait_for(lambda: pose_refused(hub, "gimbal"), 5.0, "a pose refused for the gimbal")
        assert hub.state().streams["gimbal"].count == 0
    await asyncio.get_running_loop().shutdown_default_executor()
