"""The fake autopilot's profiles seen from a plain pymavlink GCS: what streams unasked, and
which requests change it."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from test_sitl_fake import Gcs

from sitl.autopilot import FakeAutopilot, Profile, free_udp_port
from sitl.scenario import Scenario

GPI = mav2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
ATT = mav2.MAVLINK_MSG_ID_ATTITUDE


def _fly(profile: Profile, scenario: Scenario | None = None) -> Iterator[tuple[FakeAutopilot, Gcs]]:
    port = free_udp_port()
    gcs = Gcs(port)
    try:
        with FakeAutopilot(f"udpout://127.0.0.1:{port}", scenario=scenario, profile=profile) as f:
            gcs.recv("HEARTBEAT")
            yield f, gcs
    finally:
        gcs.sock.close()


@pytest.fixture
def ardupilot() -> Iterator[tuple[FakeAutopilot, Gcs]]:
    yield from _fly("ardupilot")


def _types(gcs: Gcs, seconds: float) -> set[str]:
    seen: set[str] = set()
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        try:
            data, gcs.peer = gcs.sock.recvfrom(65535)
        except TimeoutError:
            continue
        seen.update(m.get_type() for m in gcs.mav.parse_buffer(data) or [])
    return seen


def _interval(gcs: Gcs, msg_id: int, interval_us: float) -> int:
    gcs.send(
        gcs.mav.command_long_encode(
            1, 1, mav2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us, 0, 0, 0, 0, 0
        )
    )
    return int(gcs.recv("COMMAND_ACK", command=mav2.MAV_CMD_SET_MESSAGE_INTERVAL).result)


def test_ardupilot_streams_only_heartbeats_until_asked(
    ardupilot: tuple[FakeAutopilot, Gcs],
) -> None:
    fake, gcs = ardupilot
    assert _types(gcs, 0.6) <= {"HEARTBEAT"}
    assert _interval(gcs, GPI, 100_000) == mav2.MAV_RESULT_ACCEPTED
    gcs.recv("GLOBAL_POSITION_INT")
    assert fake.stream_rate_hz(GPI) == pytest.approx(10.0)
    # -1 stops the stream; 0 is "the default rate", which here is none
    assert _interval(gcs, GPI, -1) == mav2.MAV_RESULT_ACCEPTED
    assert fake.stream_rate_hz(GPI) == 0.0
    _interval(gcs, GPI, 50_000)
    assert _interval(gcs, GPI, 0) == mav2.MAV_RESULT_ACCEPTED
    assert fake.stream_rate_hz(GPI) == 0.0


def test_ardupilot_request_data_stream_sets_the_group_and_resets_intervals(
    ardupilot: tuple[FakeAutopilot, Gcs],
) -> None:
    fake, gcs = ardupilot
    m = gcs.mav
    gcs.send(m.request_data_stream_encode(1, 1, mav2.MAV_DATA_STREAM_EXTENDED_STATUS, 4, 1))
    gcs.recv("GPS_RAW_INT")
    gcs.recv("SYS_STATUS")
    assert fake.stream_rate_hz(mav2.MAVLINK_MSG_ID_GPS_RAW_INT) == pytest.approx(4.0)
    assert fake.stream_rate_hz(GPI) == 0.0
    _interval(gcs, ATT, 20_000)  # 50 Hz, then a GCS asks for the group at 2 Hz
    fake.gcs_request_data_stream(mav2.MAV_DATA_STREAM_EXTRA1, 2)
    assert fake.stream_rate_hz(ATT) == pytest.approx(2.0)
    gcs.send(m.request_data_stream_encode(1, 1, mav2.MAV_DATA_STREAM_ALL, 0, 0))
    time.sleep(0.2)
    assert fake.stream_rate_hz(mav2.MAVLINK_MSG_ID_GPS_RAW_INT) == 0.0
    assert fake.stream_rate_hz(ATT) == 0.0
    assert [r.stream_id for r in fake.stream_requests] == [
        mav2.MAV_DATA_STREAM_EXTENDED_STATUS,
        mav2.MAV_DATA_STREAM_EXTRA1,
        mav2.MAV_DATA_STREAM_ALL,
    ]


def test_a_forced_rejection_of_set_message_interval_changes_nothing(
    ardupilot: tuple[FakeAutopilot, Gcs],
) -> None:
    fake, gcs = ardupilot
    fake.command_results[mav2.MAV_CMD_SET_MESSAGE_INTERVAL] = mav2.MAV_RESULT_UNSUPPORTED
    assert _interval(gcs, GPI, 100_000) == mav2.MAV_RESULT_UNSUPPORTED
    assert fake.stream_rate_hz(GPI) == 0.0


def test_px4_onboard_streams_fast_and_is_never_slowed() -> None:
    for fake, gcs in _fly("px4-onboard", Scenario(autopilot="px4")):
        assert fake.stream_rate_hz(ATT) == pytest.approx(50.0)
        gcs.recv("ATTITUDE_QUATERNION")
        assert _interval(gcs, ATT, 100_000) == mav2.MAV_RESULT_ACCEPTED
        assert _interval(gcs, ATT, -1) == mav2.MAV_RESULT_ACCEPTED
        assert fake.stream_rate_hz(ATT) == pytest.approx(50.0)
        _interval(gcs, ATT, 5_000)  # faster is fine
        assert fake.stream_rate_hz(ATT) == pytest.approx(200.0)


def test_lab_streams_everything_and_ignores_request_data_stream() -> None:
    for fake, gcs in _fly("lab"):
        assert {"GLOBAL_POSITION_INT", "ATTITUDE", "GPS_RAW_INT"} <= _types(gcs, 0.6)
        gcs.send(gcs.mav.request_data_stream_encode(1, 1, mav2.MAV_DATA_STREAM_ALL, 0, 0))
        time.sleep(0.2)
        assert fake.stream_rate_hz(GPI) == pytest.approx(10.0)


def test_a_profile_must_match_the_flavour() -> None:
    with pytest.raises(ValueError, match="px4"):
        FakeAutopilot("udpout://127.0.0.1:9", profile="px4-onboard")
    with pytest.raises(ValueError, match="one of"):
        FakeAutopilot("udpout://127.0.0.1:9", profile="betaflight")  # type: ignore[arg-type]
