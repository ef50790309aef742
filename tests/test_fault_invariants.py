"""The SITL invariant (`sitl.invariants`): it passes on what sard sends and catches what it must.

A plain pymavlink sender plays a buggy sard towards the real fake autopilot over UDP on
127.0.0.1: NaN and out-of-range positions, (0, 0), wrong source ids. Every run of `run_demo`
(the e2e tests, `benchmarks/soak.py`) applies the same check to the real sard.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.invariants import SARD_COMPONENT, assert_outgoing_ok, check_outgoing

pytestmark = pytest.mark.fault


class Sender:
    """Listens where the fake sends; answers from a chosen (system, component)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(3.0)
        _, self.peer = self.sock.recvfrom(65535)

    def send(self, msg: object, src: tuple[int, int] = (1, SARD_COMPONENT)) -> None:
        mav = mav2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
        self.sock.sendto(msg.pack(mav), self.peer)  # type: ignore[attr-defined]


@pytest.fixture
def link() -> Iterator[tuple[FakeAutopilot, Sender]]:
    port = free_udp_port()
    with FakeAutopilot(f"udpout://127.0.0.1:{port}") as fake:
        sender = Sender(port)
        try:
            yield fake, sender
        finally:
            sender.sock.close()


def _text(text: str) -> mav2.MAVLink_statustext_message:
    return mav2.MAVLink_statustext_message(6, text.encode(), 0, 0)


def _roi(lat: float, lon: float) -> mav2.MAVLink_command_int_message:
    return mav2.MAVLink_command_int_message(
        1, 1, 6, 195, 0, 0, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0.0
    )


async def test_good_messages_pass(link: tuple[FakeAutopilot, Sender]) -> None:
    fake, tx = link
    tx.send(_text("SAR PERSON 50.294249,18.673323 92%"))
    tx.send(_roi(50.294249, 18.673323))
    await wait_for(lambda: len(fake.statustexts) == 1 and len(fake.commands) == 1, 3.0, "records")
    assert_outgoing_ok(fake)


@pytest.mark.parametrize(
    ("send", "expected"),
    [
        (lambda tx: tx.send(_text("SAR PERSON nan,18.673323 92%")), "non-finite"),
        (lambda tx: tx.send(_text("SAR PERSON 95.000000,18.673323 92%")), "out-of-range"),
        (lambda tx: tx.send(_text("SAR PERSON 50.1,18.6 92%"), src=(255, 190)), "from 255/190"),
        (lambda tx: tx.send(_roi(0.0, 0.0)), "0,0"),
        (lambda tx: tx.send(_roi(50.0, 18.0), src=(1, 1)), "from 1/1"),
    ],
)
async def test_bad_messages_are_caught(
    link: tuple[FakeAutopilot, Sender], send: object, expected: str
) -> None:
    fake, tx = link
    send(tx)  # type: ignore[operator]
    await wait_for(lambda: check_outgoing(fake), 3.0, "a violation")
    problems = check_outgoing(fake)
    assert any(expected in p for p in problems), problems
    with pytest.raises(AssertionError, match="sard sent bad MAVLink"):
        assert_outgoing_ok(fake)
