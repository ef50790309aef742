"""TelemetryHub against the fake autopilot over real MAVLink/UDP on 127.0.0.1."""

from __future__ import annotations

import asyncio
import functools
import math
import time

import mavsdk.mavsdk as sync_mavsdk
import pytest
from link_support import connected_hub, fake_fixture, hub_fixture, pose_refused

from sard.config.link import MavlinkConfig
from sard.mavlink import MavlinkOut
from sard.mavlink.presence import Presence
from sard.telemetry import PoseUnavailable, TelemetryHub
from sard.telemetry.buffer import euler_deg
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.scenario import Flight, Scenario

pytestmark = pytest.mark.e2e

ORBIT = Scenario(name="orbit", arm_at_s=0.0, flight=Flight(pattern="orbit", altitude_m=30.0))

fake = fake_fixture(scenario=ORBIT)
hub = hub_fixture()


def _angle_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


async def test_values_arrive_and_match_the_flown_pose(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    await wait_for(
        lambda: hub.pose_at(time.monotonic() - 0.05),
        8.0,
        "a full pose",
        retry_on=(PoseUnavailable,),
    )

    def settled() -> bool:
        s = hub.state()
        return (
            s.healthy
            and s.armed is True
            and s.in_air is True
            and s.flight_mode == "MISSION"
            and s.streams["attitude"].rate_hz > 5
        )

    # the quaternion at the rate the hub asked for: ArduPilot streams none by default
    await wait_for(settled, 5.0, "armed, in the air, in MISSION mode, attitude at > 5 Hz")
    t = time.monotonic() - 0.1
    pose = hub.pose_at(t)
    truth = fake.true_pose(t)
    # position sampled at 10 Hz while moving 5 m/s: interpolation keeps it within ~1 m
    north_m = (pose.lat_deg - truth.lat_deg) * 111_320
    east_m = (pose.lon_deg - truth.lon_deg) * 111_320 * math.cos(math.radians(truth.lat_deg))
    assert math.hypot(north_m, east_m) < 1.5
    assert abs(pose.alt_rel_m - truth.alt_rel_m) < 1.0
    assert _angle_diff(pose.yaw_deg, truth.yaw_deg) < 3.0
    assert abs(pose.roll_deg - truth.roll_deg) < 1.0
    assert pose.gimbal_yaw_deg is not None and pose.gimbal_pitch_deg is not None
    assert _angle_diff(pose.gimbal_yaw_deg, truth.gimbal_yaw_deg) < 3.0
    assert abs(pose.gimbal_pitch_deg - truth.gimbal_pitch_deg) < 1.0
    assert pose.fix_type == 3 and pose.satellites == 14
    await wait_for(lambda: hub.state().home is not None, 3.0, "HOME_POSITION (0.5 Hz)")
    home = hub.state().home
    assert home is not None and abs(home[0] - ORBIT.origin.lat_deg) < 1e-6
    # the stream keeper asks once it has seen what streams unasked (`STREAM_GRACE_S`)
    await wait_for(
        lambda: any(c.command == 511 and int(c.params[0]) == 31 for c in fake.commands),
        3.0,
        "ATTITUDE_QUATERNION asked for",
    )
    euler = hub.euler_deg()
    assert euler is not None and _angle_diff(euler[2] % 360, euler_deg(pose.q)[0]) < 10


async def test_loss_counts_the_start_up_exchange_and_loses_nothing(hub: TelemetryHub) -> None:
    """sard owns the link's socket, so every frame is counted from the first one on, the
    replies to MAVSDK's own start-up requests included (through the old forwarding side socket
    those went missing and read as loss on a perfect link: the CI failure of stop 13)."""
    assert hub.state().loss is not None

    def received() -> int:
        loss = hub.state().loss
        return 0 if loss is None else loss.received

    await wait_for(lambda: received() > 100, 5.0, "100 frames counted")
    loss = hub.state().loss
    assert loss is not None
    assert loss.lost == 0 and loss.window_loss == 0.0 and loss.duplicates == 0, loss
    sock = hub.state().socket
    assert sock is not None and sock.foreign == 0 and sock.peer is not None


async def test_pose_is_refused_when_stale(hub: TelemetryHub, fake: FakeAutopilot) -> None:
    await wait_for(
        lambda: hub.pose_at(time.monotonic()), 8.0, "a full pose", retry_on=(PoseUnavailable,)
    )
    with pytest.raises(PoseUnavailable, match="newest sample"):
        hub.pose_at(time.monotonic() + 2.0)
    with pytest.raises(PoseUnavailable, match="oldest sample"):
        hub.pose_at(time.monotonic() - 60.0)
    fake.gps_loss(3.0)
    await wait_for(
        functools.partial(pose_refused, hub, "position", "gps"), 2.0, "no pose without GPS"
    )


async def test_armed_changes_follow_the_scenario() -> None:
    sc = Scenario(name="hop", arm_at_s=1.5, disarm_at_s=3.5)
    with FakeAutopilot(f"udpout://127.0.0.1:{free_udp_port()}", scenario=sc) as fake:
        async with connected_hub(fake) as hub:
            seen: list[bool] = []
            async with asyncio.timeout(8.0):
                async for armed in hub.armed_changes():
                    seen.append(armed)
                    if seen[-2:] == [True, False]:
                        break
            # [False, True, False], or [True, False] when the first heartbeat we saw was armed
            assert seen in ([False, True, False], [True, False])
            await hub.wait_armed(False, timeout_s=1.0)  # already disarmed: returns at once
            # armed and flight mode come from one HEARTBEAT but reach Python through two
            # MAVSDK streams, in either order
            await wait_for(lambda: hub.state().flight_mode == "STABILIZED", 2.0, "the mode")


async def test_gimbal_yaw_in_vehicle_frame_comes_out_in_earth_frame() -> None:
    """ArduPilot-style gimbals report yaw relative to the vehicle; `Pose` is earth frame."""
    url = f"udpout://127.0.0.1:{free_udp_port()}"
    with FakeAutopilot(url, scenario=ORBIT, gimbal_frame="vehicle") as f:
        async with connected_hub(f) as hub:
            await wait_for(
                lambda: hub.pose_at(time.monotonic() - 0.1),
                8.0,
                "a full pose",
                retry_on=(PoseUnavailable,),
            )
            t = time.monotonic() - 0.1
            pose, truth = hub.pose_at(t), f.true_pose(t)
    assert pose.gimbal_yaw_deg is not None and pose.gimbal_pitch_deg is not None
    assert _angle_diff(pose.gimbal_yaw_deg, truth.gimbal_yaw_deg) < 3.0
    assert abs(pose.gimbal_pitch_deg - truth.gimbal_pitch_deg) < 1.0


async def test_no_plugin_sard_made_is_alive_when_mavsdk_is_destroyed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Found by a native abort in a full run of the suite (the fuzz test's core): MAVSDK 4
    aborts the process when a plugin still exists as it is destroyed, and a plugin left to the
    garbage collector can be mid-destruction on another thread just then. So every plugin sard
    makes (`MavlinkOut`'s, `Presence`'s) must already be destroyed when the hub destroys MAVSDK;
    before the fix `MavlinkOut`'s three were still alive, left to the wrapper and the collector.
    """
    alive: list[str] = []
    destroys: list[int] = []
    original = sync_mavsdk.Mavsdk.destroy

    def destroy(self: sync_mavsdk.Mavsdk) -> None:
        if self._handle:
            destroys.append(1)
            for child in list(self._children):  # its systems, then their plugins (weakly held)
                plugins = list(getattr(child, "_plugins", ()))
                alive.extend(type(p).__name__ for p in plugins if getattr(p, "_handle", None))
        original(self)

    monkeypatch.setattr(sync_mavsdk.Mavsdk, "destroy", destroy)
    with FakeAutopilot(f"udpout://127.0.0.1:{free_udp_port()}", scenario=ORBIT) as fake:
        async with connected_hub(fake) as hub:
            out = MavlinkOut(hub, MavlinkConfig())
            assert await out.send_text("plugins then MAVSDK")
            zero = functools.partial(int, 0)
            presence = Presence(hub, MavlinkConfig(), status=zero, persons=zero, frames=zero)
            named = {"time_boot_ms": 0, "name": "SARD_TEST", "value": 1}
            await presence._send("NAMED_VALUE_INT", named)
            assert presence.sent == 1
    assert destroys == [1]
    assert alive == [], alive  # out and presence are still referenced here: nothing collected
