"""sard's MAVLink identity (`sard.telemetry.identity`): the vehicle's system id, sard's own
component, its heartbeat's status; against fake autopilots with other system ids over real
MAVLink/UDP on 127.0.0.1."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from hypothesis import given
from hypothesis import strategies as st
from link_support import HEALTHY, connected_hub
from pymavlink.dialects.v20 import ardupilotmega as mav2

from sard.config.link import MavlinkConfig, TelemetryConfig
from sard.config.load import parse_config
from sard.errors import ConfigError
from sard.mavlink import MavlinkOut
from sard.telemetry import TelemetryHub
from sard.telemetry.identity import (
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    HeartbeatStatus,
    Identity,
    autopilot_system_id,
)
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.invariants import assert_outgoing_ok
from sitl.scenario import Flight, Scenario

ORBIT = Scenario(name="orbit", arm_at_s=0.0, flight=Flight(pattern="orbit", altitude_m=30.0))
SARD = 191


def _heartbeat(system: int, component: int, *, kind: int, autopilot: int, status: int = 0) -> bytes:
    mav = mav2.MAVLink(None, srcSystem=system, srcComponent=component)
    return bytes(mav2.MAVLink_heartbeat_message(kind, autopilot, 0, 0, status, 3).pack(mav))


def _decode(data: bytes) -> list[mav2.MAVLink_message]:
    parser = mav2.MAVLink(None)
    out = parser.parse_buffer(data) or []
    assert parser.total_receive_errors == 0
    return out


# --------------------------------------------------------------------------- the bytes
def test_only_an_autopilot_heartbeat_gives_the_system_id() -> None:
    gcs = _heartbeat(255, 190, kind=mav2.MAV_TYPE_GCS, autopilot=mav2.MAV_AUTOPILOT_INVALID)
    other = _heartbeat(4, 191, kind=18, autopilot=mav2.MAV_AUTOPILOT_INVALID)
    copter = _heartbeat(
        7, 1, kind=mav2.MAV_TYPE_QUADROTOR, autopilot=mav2.MAV_AUTOPILOT_ARDUPILOTMEGA
    )
    px4_gcs_typed = _heartbeat(9, 1, kind=mav2.MAV_TYPE_GCS, autopilot=mav2.MAV_AUTOPILOT_PX4)
    assert autopilot_system_id(gcs) is None
    assert autopilot_system_id(other) is None
    assert autopilot_system_id(px4_gcs_typed) is None
    assert autopilot_system_id(copter) == 7
    assert autopilot_system_id(gcs + other + copter) == 7
    assert autopilot_system_id(copter[:-1]) is None  # a bad CRC is no heartbeat


@given(
    status=st.integers(0, 8),
    was=st.integers(0, 8),
    seq=st.integers(0, 255),
    system=st.integers(1, 255),
)
def test_the_status_rewrite_keeps_the_frame_valid(
    status: int, was: int, seq: int, system: int
) -> None:
    mav = mav2.MAVLink(None, srcSystem=system, srcComponent=SARD)
    mav.seq = seq
    own = bytes(mav2.MAVLink_heartbeat_message(18, 8, 0, 0, was, 3).pack(mav))
    text = bytes(mav2.MAVLink_statustext_message(4, b"SAR PERSON", 0, 0).pack(mav))
    foreign = _heartbeat(system, 1, kind=2, autopilot=3, status=was)
    beats = HeartbeatStatus(status)
    beats.identity = Identity(system, SARD)
    out = beats.rewrite(own + text + foreign)
    beat, txt, other = _decode(out)
    assert beat.system_status == status and beat.get_seq() == seq
    assert (beat.get_srcSystem(), beat.get_srcComponent()) == (system, SARD)
    assert out[len(own) :] == text + foreign  # nothing else touched
    assert other.system_status == was and txt.text == "SAR PERSON"


@pytest.mark.parametrize("component_id", [0, 256])
def test_the_component_id_is_bounded(component_id: int) -> None:
    with pytest.raises(ConfigError, match="component_id"):
        parse_config({"telemetry": {"component_id": component_id}})


# --------------------------------------------------------------------------- over MAVLink
@pytest.fixture
def vehicle7() -> Iterator[FakeAutopilot]:
    url = f"udpout://127.0.0.1:{free_udp_port()}"
    with FakeAutopilot(url, scenario=ORBIT, system_id=7, profile="ardupilot") as fake:
        yield fake


def _from(fake: FakeAutopilot, source: tuple[int, int]) -> list[int]:
    """The system_status of each heartbeat ``fake`` heard from ``source``."""
    return [h.system_status for h in fake.heartbeats if h.source == source]


@pytest.mark.e2e
async def test_a_second_vehicle_gets_everything_as_its_own_system_from_sards_component(
    vehicle7: FakeAutopilot,
) -> None:
    """The issue's Done-when: vehicle 7 hears sard as 7/191 — heartbeats, the stream requests
    (COMMAND_LONG), STATUSTEXTs, the waypoint's mission upload — and nothing addressed to
    another system."""
    fake = vehicle7
    async with connected_hub(fake, ready=HEALTHY) as hub:
        assert hub.identity == Identity(7, SARD)
        out = MavlinkOut(hub, MavlinkConfig(mark="waypoint", mark_enabled=True))
        outcome = await out.report_person(50.2951, 18.6742, 0.9, 3.0, track_id=1)
        assert outcome.sent and outcome.mark is not None and outcome.mark.ok, outcome
        await wait_for(lambda: len(fake.statustexts) >= 2, 5.0, "the report and the mark's text")
    assert fake.commands and fake.uploads
    assert {c.source for c in fake.commands} == {(7, SARD)}
    assert {t.source for t in fake.statustexts} == {(7, SARD)}
    assert {h.source for h in fake.heartbeats} == {(7, SARD)}
    assert fake.misaddressed == 0
    assert_outgoing_ok(fake)


@pytest.mark.e2e
async def test_a_configured_component_id_and_the_heartbeat_status(vehicle7: FakeAutopilot) -> None:
    fake = vehicle7
    me = (7, 250)
    async with connected_hub(fake, component_id=250) as hub:
        await wait_for(lambda: _from(fake, me), 3.0, "sard's heartbeat")
        assert _from(fake, me)[-1] == MAV_STATE_STANDBY  # starting: nothing said it is healthy
        hub.heartbeat.status = MAV_STATE_ACTIVE
        await wait_for(lambda: _from(fake, me)[-1] == MAV_STATE_ACTIVE, 3.0, "ACTIVE")
        hub.heartbeat.status = MAV_STATE_CRITICAL
        await wait_for(lambda: _from(fake, me)[-1] == MAV_STATE_CRITICAL, 3.0, "CRITICAL")
        n = len(fake.heartbeats)
        await wait_for(lambda: len(fake.heartbeats) >= n + 2, 3.5, "two more heartbeats")
        assert set(_from(fake, me)[n:]) == {MAV_STATE_CRITICAL}  # one heartbeat, one status
    assert {h.source for h in fake.heartbeats} == {me}


@pytest.mark.e2e
async def test_udpout_announces_itself_until_the_vehicle_is_heard() -> None:
    """sard sends first (the vehicle's end listens and answers whoever it heard): it announces
    as 1/191, then speaks as the vehicle's 7/191."""
    port = free_udp_port()
    with FakeAutopilot(f"udpin://127.0.0.1:{port}", scenario=ORBIT, system_id=7) as fake:
        async with connected_hub(fake, connect=f"udpout://127.0.0.1:{port}") as hub:
            assert hub.identity == Identity(7, SARD)
            await wait_for(lambda: _from(fake, (7, SARD)), 3.0, "heartbeats as 7/191")
            assert isinstance(hub, TelemetryHub)
        sources = [h.source for h in fake.heartbeats]
    assert sources[0] == (1, SARD) and sources[-1] == (7, SARD)
    assert set(sources) == {(1, SARD), (7, SARD)}
    assert TelemetryConfig(connect=f"udpout://127.0.0.1:{port}").component_id == SARD


@pytest.mark.e2e
async def test_a_tcp_link_speaks_as_the_vehicles_system_from_its_first_message() -> None:
    """sard owns a TCP link's stream as it owns a UDP socket (`streamlink`): MAVSDK is made as
    7/191 once vehicle 7's heartbeat arrived, so nothing ever goes out as 1/191 (MAVSDK's own
    TCP connection needed a second instance for this)."""
    with FakeAutopilot("tcpin://127.0.0.1:0", scenario=ORBIT, system_id=7) as fake:
        url = f"tcpout://127.0.0.1:{fake.port}"
        async with connected_hub(fake, connect=url, connect_timeout_s=5.0) as hub:
            assert hub.identity == Identity(7, SARD)
            out = MavlinkOut(hub, MavlinkConfig())
            assert await out.send_text("SAR TEST over tcp", "info")
            await wait_for(lambda: fake.statustexts, 5.0, "the text")
            hub.heartbeat.status = MAV_STATE_ACTIVE
            await wait_for(lambda: MAV_STATE_ACTIVE in _from(fake, (7, SARD)), 3.0, "ACTIVE")
    assert {t.source for t in fake.statustexts} == {(7, SARD)}
    assert {h.source for h in fake.heartbeats} == {(7, SARD)}
    assert fake.misaddressed == 0
