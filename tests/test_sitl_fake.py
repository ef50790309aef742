"""The fake autopilot seen from a plain pymavlink GCS over UDP (no MAVSDK): protocol answers."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl.autopilot import FakeAutopilot, free_udp_port, main, wait_for


class Gcs:
    """A minimal GCS: listens where the fake sends, answers to the fake's source address."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.mav = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.peer: tuple[str, int] | None = None

    def recv(self, kind: str, timeout_s: float = 3.0, **match: Any) -> Any:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            try:
                data, self.peer = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() == kind and all(getattr(msg, k) == v for k, v in match.items()):
                    return msg
        raise AssertionError(f"no {kind} {match} within {timeout_s} s")

    def send(self, msg: Any) -> None:
        assert self.peer is not None, "call recv() first to learn the fake's address"
        self.sock.sendto(msg.pack(self.mav), self.peer)


@pytest.fixture
def link() -> Iterator[tuple[FakeAutopilot, Gcs]]:
    port = free_udp_port()
    gcs = Gcs(port)
    try:
        with FakeAutopilot(f"udpout://127.0.0.1:{port}") as fake:
            gcs.recv("HEARTBEAT")
            yield fake, gcs
    finally:
        gcs.sock.close()


def test_heartbeat_flavour_and_requested_messages(link: tuple[FakeAutopilot, Gcs]) -> None:
    fake, gcs = link
    hb = gcs.recv("HEARTBEAT")
    assert (hb.type, hb.autopilot) == (mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.get_srcComponent() == 1
    m = gcs.mav
    gcs.send(
        m.command_long_encode(
            1,
            1,
            mav2.MAV_CMD_REQUEST_MESSAGE,
            0,
            mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            0,
            0,
            0,
            0,
            0,
            0,
        )
    )
    ver = gcs.recv("AUTOPILOT_VERSION")
    assert ver.capabilities & mav2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    for msg_id, kind in (
        (mav2.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION, "GIMBAL_MANAGER_INFORMATION"),
        (mav2.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION, "GIMBAL_DEVICE_INFORMATION"),
    ):
        gcs.send(
            m.command_long_encode(1, 1, mav2.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)
        )
        assert gcs.recv(kind).gimbal_device_id == 1
    gcs.send(m.command_long_encode(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0))
    assert gcs.recv("COMMAND_ACK", command=31337).result == mav2.MAV_RESULT_UNSUPPORTED
    assert [c.command for c in fake.commands][-1] == 31337


def test_params_timesync_and_mission_clear(link: tuple[FakeAutopilot, Gcs]) -> None:
    fake, gcs = link
    m = gcs.mav
    gcs.send(m.param_set_encode(1, 1, b"SR0_EXTRA1", 4.0, mav2.MAV_PARAM_TYPE_REAL32))
    assert gcs.recv("PARAM_VALUE", param_id="SR0_EXTRA1").param_value == 4.0
    gcs.send(m.param_request_list_encode(1, 1))
    names = {gcs.recv("PARAM_VALUE").param_id for _ in range(3)}
    assert names == {"MNT1_TYPE", "SR0_EXTRA1", "SYSID_THISMAV"}
    gcs.send(m.timesync_encode(0, 123456789))
    assert gcs.recv("TIMESYNC", ts1=123456789).tc1 > 0
    fake.set_mission([{"command": 16, "x": 1, "y": 2, "z": 3.0, "current": 1}])
    gcs.send(m.mission_clear_all_encode(1, 1))
    assert gcs.recv("MISSION_ACK").type == mav2.MAV_MISSION_ACCEPTED
    assert fake.mission == []


async def test_statustext_chunks_are_reassembled(link: tuple[FakeAutopilot, Gcs]) -> None:
    fake, gcs = link
    text = "A" * 50 + "B" * 50 + "tail"
    for seq, i in enumerate(range(0, len(text), 50)):
        gcs.send(gcs.mav.statustext_encode(2, text[i : i + 50].encode(), id=7, chunk_seq=seq))
    gcs.send(gcs.mav.statustext_encode(6, b"alone"))
    await wait_for(lambda: len(fake.statustexts) >= 2, 3.0, "both texts at the fake")
    [long, alone] = fake.statustexts
    assert (long.text, long.severity, long.id, len(long.chunks)) == (text, 2, 7, 3)
    assert (alone.text, alone.id, alone.source) == ("alone", 0, (255, 190))


def test_cli_records_and_refuses_a_bad_scenario(tmp_path: Path) -> None:
    record = tmp_path / "r.json"
    port = free_udp_port()
    assert (
        main(
            [
                "--connect",
                f"udpout://127.0.0.1:{port}",
                "--duration",
                "0.3",
                "--record",
                str(record),
            ]
        )
        == 0
    )
    assert json.loads(record.read_text(encoding="utf-8"))["sent"] > 0
    bad = tmp_path / "bad.toml"
    bad.write_text("[flight]\npattern = 'loop'\n", encoding="utf-8")
    assert main(["--scenario", str(bad), "--duration", "0.1"]) == 2
    assert main(["--connect", "tcp://nowhere", "--duration", "0.1"]) == 2
