"""sard asks for its streams (`sard.telemetry.streams`), against fake autopilots that stream
only what they are asked for (the ``ardupilot`` profile) or more (``px4-onboard``), over real
MAVLink/UDP on 127.0.0.1."""

from __future__ import annotations

import json
import time
from collections.abc import Awaitable, Callable, Iterator

import pytest
from link_support import connected_hub
from mavsdk.plugins.mavlink_direct import MavlinkMessage
from pymavlink.dialects.v20 import ardupilotmega as mav2

from sard.config.link import TelemetryConfig
from sard.service.health import link_health
from sard.telemetry import PoseUnavailable, TelemetryHub
from sard.telemetry.streams import StreamKeeper, wanted_streams
from sitl.autopilot import FakeAutopilot, Profile, free_udp_port, wait_for
from sitl.scenario import Flight, Scenario

pytestmark = pytest.mark.e2e

SET_INTERVAL = mav2.MAV_CMD_SET_MESSAGE_INTERVAL
GPI = mav2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
ATT = mav2.MAVLINK_MSG_ID_ATTITUDE
ATTQ = mav2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
GPS = mav2.MAVLINK_MSG_ID_GPS_RAW_INT
ORBIT = Scenario(name="orbit", arm_at_s=0.0, flight=Flight(pattern="orbit", altitude_m=30.0))
PX4 = Scenario(name="px4", autopilot="px4", arm_at_s=0.0, flight=Flight(altitude_m=30.0))


def _fake(profile: Profile, scenario: Scenario = ORBIT) -> Iterator[FakeAutopilot]:
    url = f"udpout://127.0.0.1:{free_udp_port()}"
    with FakeAutopilot(url, scenario=scenario, profile=profile) as fake:
        yield fake


@pytest.fixture
def ardupilot() -> Iterator[FakeAutopilot]:
    yield from _fake("ardupilot")


def _pose_now(hub: TelemetryHub) -> bool:
    hub.pose_at(time.monotonic() - 0.05)
    return True


async def _pose(hub: TelemetryHub, timeout_s: float = 8.0) -> None:
    await wait_for(lambda: _pose_now(hub), timeout_s, "a pose", retry_on=(PoseUnavailable,))


def _since_up(hub: TelemetryHub) -> float:
    return hub.state().since_change_s or 0.0


def _asked(fake: FakeAutopilot, msg_id: int) -> list[float]:
    """The intervals (µs) sard asked ``msg_id`` at."""
    return [
        c.params[1] for c in fake.commands if c.command == SET_INTERVAL and c.params[0] == msg_id
    ]


async def test_ardupilot_streams_after_sard_asks_and_the_link_is_healthy(
    ardupilot: FakeAutopilot,
) -> None:
    async with connected_hub(ardupilot) as hub:
        await _pose(hub)
        await wait_for(lambda: hub.state().healthy, 3.0, "a healthy link")
        assert link_health(hub.state(), 0.5).level == "ok"
        await wait_for(lambda: hub.state().in_air is True, 4.0, "EXTENDED_SYS_STATE")
        # HOME_POSITION: MAVSDK asks for it once (REQUEST_MESSAGE); sard when it goes stale
        await wait_for(lambda: hub.state().home is not None, 4.0, "HOME_POSITION")
    for msg_id in (GPI, ATTQ, ATT, GPS, mav2.MAVLINK_MSG_ID_SYS_STATUS,
                   mav2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                   mav2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS):  # fmt: skip
        assert _asked(ardupilot, msg_id), f"sard never asked for message {msg_id}"
    assert _asked(ardupilot, GPI)[0] == pytest.approx(100_000)  # position_rate_hz = 10
    assert not ardupilot.stream_requests  # every interval was accepted: no fallback


async def test_a_rejected_interval_falls_back_to_request_data_stream(
    ardupilot: FakeAutopilot,
) -> None:
    ardupilot.command_results[SET_INTERVAL] = mav2.MAV_RESULT_UNSUPPORTED
    async with connected_hub(ardupilot) as hub:
        await _pose(hub)
        await wait_for(lambda: hub.state().healthy, 3.0, "a healthy link")
        groups = {r.stream_id for r in ardupilot.stream_requests}
        assert {
            mav2.MAV_DATA_STREAM_POSITION,
            mav2.MAV_DATA_STREAM_EXTRA1,
            mav2.MAV_DATA_STREAM_EXTENDED_STATUS,
            mav2.MAV_DATA_STREAM_EXTRA3,
        } <= groups
        assert ardupilot.stream_rate_hz(GPI) == pytest.approx(10.0)
        # rejected once: each message is not asked by interval again
        tried = len([c for c in ardupilot.commands if c.command == SET_INTERVAL])
        await wait_for(lambda: hub.state().in_air is True, 4.0, "EXTENDED_SYS_STATE")
        assert len([c for c in ardupilot.commands if c.command == SET_INTERVAL]) == tried


async def test_a_gcs_resetting_the_rates_mid_flight_is_repaired(
    ardupilot: FakeAutopilot,
) -> None:
    async with connected_hub(ardupilot) as hub:
        await _pose(hub)
        asked = len(_asked(ardupilot, GPI))
        ardupilot.gcs_request_data_stream(mav2.MAV_DATA_STREAM_POSITION, 1)  # ArduPilot: 1 Hz
        assert ardupilot.stream_rate_hz(GPI) == pytest.approx(1.0)
        await wait_for(lambda: len(_asked(ardupilot, GPI)) > asked, 6.0, "position re-asked")
        await wait_for(lambda: ardupilot.stream_rate_hz(GPI) >= 9.0, 2.0, "10 Hz again")
        # and a stream stopped outright
        ardupilot.gcs_request_data_stream(mav2.MAV_DATA_STREAM_EXTENDED_STATUS, 0, start=False)
        await wait_for(lambda: not hub.state().fresh, 4.0, "GPS_RAW_INT missed")
        await wait_for(lambda: hub.state().healthy, 6.0, "GPS_RAW_INT re-asked")
        await _pose(hub, 2.0)


async def test_px4_onboard_rates_are_never_lowered() -> None:
    for fake in _fake("px4-onboard", PX4):
        async with connected_hub(fake) as hub:
            await _pose(hub)
            await wait_for(lambda: hub.state().healthy, 3.0, "a healthy link")
            await wait_for(lambda: hub.rate_hz("position", 1.0) > 35, 3.0, "PX4's 50 Hz")
            await wait_for(lambda: _since_up(hub) > 3.0, 4.0, "the stream keeper's first checks")
        for msg_id in (GPI, ATT, ATTQ):
            assert not _asked(fake, msg_id), f"sard asked PX4 to change message {msg_id}"
            assert fake.stream_rate_hz(msg_id) == pytest.approx(50.0)


async def test_health_names_a_missing_gps_stream() -> None:
    """An autopilot that accepts the interval but never sends GPS_RAW_INT (a router filtering
    it): sard keeps asking, the pose is refused, and health says which message is missing."""
    url = f"udpout://127.0.0.1:{free_udp_port()}"
    with FakeAutopilot(url, scenario=ORBIT, profile="ardupilot", withheld=frozenset({GPS})) as f:
        async with connected_hub(f) as hub:
            await wait_for(lambda: hub.latest_position() is not None, 5.0, "a position")
            await wait_for(lambda: hub.state().stale == ("gps",), 4.0, "gps alone stale")
            check = link_health(hub.state(), 0.5)
            assert (check.level, check.reason) == (
                "degraded",
                "stale streams: gps (GPS_RAW_INT)",
            )
            with pytest.raises(PoseUnavailable):
                hub.pose_at(time.monotonic() - 0.05)
            await wait_for(lambda: len(_asked(f, GPS)) >= 2, 6.0, "GPS_RAW_INT asked again")


class _Rates:
    """Series ages and rates set by the test."""

    def __init__(self) -> None:
        self.age: dict[str, float | None] = {}
        self.rate: dict[str, float] = {}

    def age_s(self, series: str) -> float | None:
        return self.age.get(series)

    def rate_hz(self, series: str, window_s: float) -> float:
        return self.rate.get(series, 0.0)


class _Direct:
    """Records what the keeper sends; acks SET_MESSAGE_INTERVAL with ``result``."""

    def __init__(self, result: int) -> None:
        self.result = result
        self.sent: list[tuple[str, dict[str, float]]] = []

    async def send_command(self, cmd: MavlinkMessage) -> MavlinkMessage:
        self.sent.append((cmd.message_name, json.loads(cmd.fields_json)))
        return MavlinkMessage(fields_json=json.dumps({"result": self.result}))

    async def send_message(self, msg: MavlinkMessage) -> None:
        self.sent.append((msg.message_name, json.loads(msg.fields_json)))


async def _direct_call(fn: Callable[[], Awaitable[MavlinkMessage | None]]) -> MavlinkMessage | None:
    return await fn()


def _keeper(result: int) -> tuple[StreamKeeper, _Rates, _Direct]:
    rates, direct = _Rates(), _Direct(result)
    wanted = wanted_streams(TelemetryConfig(connect="udpin://127.0.0.1:14540"))
    keeper = StreamKeeper(wanted, rates, direct, _direct_call, 1)
    return keeper, rates, direct


async def test_keeper_leaves_fast_streams_alone_and_backs_off_on_missing_ones() -> None:
    keeper, rates, direct = _keeper(mav2.MAV_RESULT_ACCEPTED)
    for series in ("position", "attitude", "euler", "gps", "in_air", "home"):
        rates.age[series], rates.rate[series] = 0.01, 50.0
    await keeper.check(0.0)
    asked = [int(f["param1"]) for _, f in direct.sent]
    assert asked == [285, 1]  # the gimbal (never seen) and SYS_STATUS (not measured) only
    direct.sent.clear()
    for t in (1.0, 2.0, 3.5, 5.0, 8.0, 9.5, 15.0):
        await keeper.check(t)
    # the gimbal is asked for again after 3 s, then 6 s later (9.5), then 12 s later (21.5)
    assert [int(f["param1"]) for _, f in direct.sent] == [285, 285]


async def test_keeper_falls_back_to_one_request_per_group() -> None:
    keeper, _rates, direct = _keeper(mav2.MAV_RESULT_DENIED)
    await keeper.check(0.0)
    streams = [(f["req_stream_id"], f["req_message_rate"]) for n, f in direct.sent
               if n == "REQUEST_DATA_STREAM"]  # fmt: skip
    assert streams == [(6, 10), (10, 20), (2, 5), (12, 10)]
    direct.sent.clear()
    await keeper.check(3.0)  # still missing: by group only, no more intervals
    assert {n for n, _ in direct.sent} == {"REQUEST_DATA_STREAM"}
