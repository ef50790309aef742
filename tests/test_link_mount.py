"""The mount check (`sard.service.health.mount_health`): ``camera.mount`` against what the
autopilot announces, on the fake autopilot over real MAVLink/UDP, and its rules on their own."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
from link_support import connected_hub
from pymavlink.dialects.v20 import ardupilotmega as mav2

from sard.service.health import MOUNT_GRACE_S, link_health, mount_health
from sard.telemetry import PoseUnavailable, TelemetryHub
from sard.telemetry.state import LinkState, StreamState
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.scenario import Flight, Scenario

SET_INTERVAL = mav2.MAV_CMD_SET_MESSAGE_INTERVAL
GIMBAL_ATTITUDE = mav2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS
HOVER = Scenario(name="hover", arm_at_s=0.0, flight=Flight(altitude_m=30.0))


def _fake(gimbal: bool) -> Iterator[FakeAutopilot]:
    url = f"udpout://127.0.0.1:{free_udp_port()}"
    with FakeAutopilot(url, scenario=HOVER, profile="ardupilot", gimbal=gimbal) as fake:
        yield fake


@pytest.fixture
def with_gimbal() -> Iterator[FakeAutopilot]:
    yield from _fake(True)


@pytest.fixture
def without_gimbal() -> Iterator[FakeAutopilot]:
    yield from _fake(False)


def _pose(hub: TelemetryHub) -> bool:
    return hub.pose_at(time.monotonic() - 0.05) is not None


@pytest.mark.e2e
async def test_a_fixed_mount_with_a_gimbal_reporting_is_degraded(
    with_gimbal: FakeAutopilot,
) -> None:
    async with connected_hub(with_gimbal, mount="fixed") as hub:
        await wait_for(lambda: hub.state().gimbals > 0, 8.0, "the gimbal announced")
        check = mount_health("fixed", hub.state())
        assert check.level == "degraded" and "reports a gimbal" in check.reason
        await wait_for(lambda: _pose(hub), 8.0, "a pose", retry_on=(PoseUnavailable,))
        assert hub.pose_at(time.monotonic() - 0.05).gimbal_q is None  # its attitude ignored
        assert link_health(hub.state(), 0.5).level == "ok"
    # and the gimbal's attitude was never asked for on a fixed mount
    asked = [c.params[0] for c in with_gimbal.commands if c.command == SET_INTERVAL]
    assert asked and GIMBAL_ATTITUDE not in asked


@pytest.mark.e2e
async def test_a_fixed_mount_without_a_gimbal_is_healthy(without_gimbal: FakeAutopilot) -> None:
    async with connected_hub(without_gimbal, mount="fixed") as hub:
        await wait_for(lambda: _pose(hub), 8.0, "a pose", retry_on=(PoseUnavailable,))
        await wait_for(lambda: hub.state().healthy, 3.0, "a healthy link")
        state = hub.state()
        assert "gimbal" not in state.stale  # no "stale streams: gimbal" for a fixed mount
        assert link_health(state, 0.5).level == "ok"
        assert mount_health("fixed", state).level == "ok"


@pytest.mark.e2e
async def test_a_gimbal_mount_sees_its_gimbal_announced(with_gimbal: FakeAutopilot) -> None:
    async with connected_hub(with_gimbal) as hub:
        await wait_for(lambda: hub.state().gimbals > 0, 8.0, "the gimbal announced")
        assert mount_health("gimbal", hub.state(), grace_s=0.0).level == "ok"


def _link(*, up_s: float | None, gimbals: int = 0, gimbal: StreamState | None = None) -> LinkState:
    streams = {"gimbal": gimbal or StreamState(0, 0, None, 0.0)}
    return LinkState(
        url="udpin://127.0.0.1:14540", connected=up_s is not None, fresh=True, connects=1,
        since_change_s=up_s, streams=streams, armed=None, in_air=None, flight_mode=None,
        fix_type=3, satellites=10, home=None, heading_deg=None, gimbals=gimbals,
    )  # fmt: skip


def test_the_mount_rules() -> None:
    # gimbal configured, none announced: ok during the grace, degraded after, saying what to set
    assert mount_health("gimbal", _link(up_s=1.0)).level == "ok"
    late = mount_health("gimbal", _link(up_s=MOUNT_GRACE_S + 0.1))
    assert late.level == "degraded" and 'camera.mount = "fixed"' in late.reason
    assert mount_health("gimbal", _link(up_s=60.0, gimbals=1)).level == "ok"
    # its attitude stream seen (once) is a gimbal too, even one that stopped since (stale: link)
    stopped = StreamState(40, 0, 30.0, 0.0)
    assert mount_health("gimbal", _link(up_s=60.0, gimbal=stopped)).level == "ok"
    # fixed: ok without a gimbal, degraded while one reports; one long gone does not count
    assert mount_health("fixed", _link(up_s=60.0)).level == "ok"
    assert mount_health("fixed", _link(up_s=60.0, gimbals=1)).level == "degraded"
    reporting = StreamState(40, 0, 0.1, 10.0)
    assert mount_health("fixed", _link(up_s=60.0, gimbal=reporting)).level == "degraded"
    assert mount_health("fixed", _link(up_s=60.0, gimbal=stopped)).level == "ok"
    assert mount_health("gimbal", _link(up_s=None)).level == "ok"  # no link: the link's check
