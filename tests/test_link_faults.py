"""Reliability of the link: black-hole, reboot, heartbeat loss, packet loss, corrupt values.

Real MAVLink over UDP on 127.0.0.1 against the fake autopilot's fault hooks.
"""

from __future__ import annotations

import asyncio
import functools
import time

import pytest
from link_support import HEALTHY, fake_fixture, hub_fixture, pose_refused
from structlog.testing import capture_logs

from sard.config.link import MavlinkConfig
from sard.mavlink import MavlinkOut
from sard.telemetry import PoseUnavailable, TelemetryHub
from sard.telemetry.seqloss import LossStats
from sitl.autopilot import FakeAutopilot, wait_for
from sitl.scenario import Flight, Scenario

pytestmark = [pytest.mark.e2e, pytest.mark.fault]
SURVEY = Scenario(name="survey", arm_at_s=0.0, flight=Flight(pattern="lawnmower"))

fake = fake_fixture(scenario=SURVEY, seed=7)
hub = hub_fixture(ready=HEALTHY)


def _pose_now(hub: TelemetryHub) -> bool:
    hub.pose_at(time.monotonic())
    return True


async def test_blackhole_5s_reported_then_resumed(hub: TelemetryHub, fake: FakeAutopilot) -> None:
    out = MavlinkOut(hub, MavlinkConfig())
    fake.blackhole(5.0)
    t0 = time.monotonic()
    await wait_for(lambda: not hub.state().fresh, 1.0, "stale streams")
    with pytest.raises(PoseUnavailable, match="newest sample"):
        hub.pose_at(time.monotonic())
    await wait_for(lambda: not hub.state().connected, 3.5, "link reported down")
    down_after = time.monotonic() - t0
    # with no heartbeat the text still goes to MAVSDK, into the black hole, but is not counted
    # as sent; and it returns at once, the black hole lasts another 1.5 s or more
    assert await out.send_text("into the void") is False
    assert (out.stats.sent, out.stats.failed) == (0, 1)
    assert time.monotonic() - t0 < 5.0
    await asyncio.sleep(max(0.0, 5.0 - (time.monotonic() - t0)))  # the black hole ends
    await wait_for(lambda: hub.state().healthy, 2.0, "link resumed")
    await wait_for(lambda: _pose_now(hub), 1.0, "a pose again", retry_on=(PoseUnavailable,))
    assert hub.state().connects == 2 and down_after <= 3.5
    assert not any(t.text == "into the void" for t in fake.statustexts)


async def test_reboot_from_new_source_port_resumes(hub: TelemetryHub, fake: FakeAutopilot) -> None:
    old_port = fake.source_port
    interval_requests = sum(1 for c in fake.commands if c.command == 511)
    fake.reboot(downtime_s=1.0)
    assert fake.source_port != old_port and fake.reboots == 1
    await wait_for(lambda: not hub.state().fresh, 2.0, "stale streams while it reboots")
    # the rebooted autopilot forgot the quaternion rate: the hub asks again, streams resume
    await wait_for(lambda: hub.state().healthy, 6.0, "streams after reboot")
    await wait_for(lambda: _pose_now(hub), 1.0, "a pose after reboot", retry_on=(PoseUnavailable,))
    # time_boot_ms started again from 0: the autopilot's clock was taken afresh, not bridged
    assert hub.feed.stamper.clocks[(1, 1)].reboots == 1
    await wait_for(
        lambda: sum(1 for c in fake.commands if c.command == 511) > interval_requests,
        3.0,
        "the rates asked for again after the reconnection's grace",
    )


@pytest.mark.slow
async def test_heartbeat_loss_is_link_down_then_up(hub: TelemetryHub, fake: FakeAutopilot) -> None:
    with capture_logs() as logs:
        fake.pause_heartbeats(4.0)
        await wait_for(lambda: not hub.state().connected, 3.5, "link down without heartbeats")
        assert hub.state().fresh  # data still flows; only the heartbeat is missing
        await wait_for(lambda: hub.state().connected, 3.0, "link up after heartbeats return")
    levels = {e["event"]: e["log_level"] for e in logs if e["event"] in ("link_down", "link_up")}
    assert levels == {"link_down": "warning", "link_up": "info"}  # issue 16: it was info


def _frames_since(hub: TelemetryHub, before: LossStats) -> int:
    """Frames the hub has counted, received or lost, since ``before``."""
    counted = hub.state().loss
    assert counted is not None
    return counted.received + counted.lost - before.received - before.lost


async def _lossy(hub: TelemetryHub, fake: FakeAutopilot, seconds: float) -> None:
    out = MavlinkOut(
        hub,
        MavlinkConfig(
            mark="waypoint",
            mark_enabled=True,
            statustext_interval_s=0.0,
            statustext_global_interval_s=0.0,
            command_timeout_s=3.0,
        ),
    )
    await wait_for(lambda: hub.state().loss is not None, 5.0, "the loss count")
    before, sent0, dropped0 = hub.state().loss, fake.sent, fake.dropped
    fake.drop_fraction = 0.2
    t_end = time.monotonic() + seconds
    poses = refused = reports = 0
    track = 0
    while time.monotonic() < t_end:
        track += 1
        outcome = await out.report_person(50.2944, 18.6735, 0.9, sigma_m=3.0, track_id=track)
        reports += 1
        assert outcome.text.startswith("SAR PERSON")
        for _ in range(10):
            try:
                hub.pose_at(time.monotonic() - 0.1)
                poses += 1
            except PoseUnavailable:
                refused += 1
            await asyncio.sleep(0.1)
    fake.drop_fraction = 0.0
    await wait_for(lambda: hub.state().healthy, 5.0, "a healthy link after the loss")
    assert hub.running and poses > refused  # 20 % loss thins the streams, it does not stop them
    assert reports >= 2 and out.stats.sent + out.stats.failed >= reports
    # the exported loss (sequence gaps) against the fake's own count of what it lost, once the
    # hub has accounted for every frame the fake had put in the air by then
    assert before is not None
    true_lost, true_sent = fake.dropped - dropped0, fake.sent - sent0
    await wait_for(
        lambda: _frames_since(hub, before) >= true_lost + true_sent, 2.0, "the frames in flight"
    )
    after = hub.state().loss
    assert after is not None
    lost, received = after.lost - before.lost, after.received - before.received
    measured, truth = lost / (lost + received), true_lost / (true_lost + true_sent)
    assert 0.1 < truth < 0.3 and abs(measured - truth) <= 0.01, (measured, truth)


async def test_packet_loss_20pct_5s(hub: TelemetryHub, fake: FakeAutopilot) -> None:
    await _lossy(hub, fake, 5.0)


@pytest.mark.slow
@pytest.mark.timeout(180)
async def test_packet_loss_20pct_60s(hub: TelemetryHub, fake: FakeAutopilot) -> None:
    await _lossy(hub, fake, 60.0)


CORRUPTIONS = [
    ("attitude", "nan", "attitude"),
    ("attitude", "inf", "attitude"),
    ("attitude", "absurd", "attitude"),
    ("position", "absurd", "position"),
    ("gimbal", "nan", "gimbal"),
]


async def test_corrupt_values_are_rejected_counted_and_give_no_pose(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    for target, kind, stream in CORRUPTIONS:
        before = hub.state().streams[stream].rejected
        fake.corrupt(target, kind)  # type: ignore[arg-type]
        await wait_for(
            lambda s=stream, b=before: hub.state().streams[s].rejected >= b + 3,  # type: ignore[misc]
            3.0,
            f"{kind} {target} rejected",
        )
        await wait_for(
            functools.partial(pose_refused, hub, stream), 2.0, f"no pose for {kind} {target}"
        )
        fake.corrupt(target, None)  # type: ignore[arg-type]
        await wait_for(lambda: _pose_now(hub), 3.0, "a pose again", retry_on=(PoseUnavailable,))
