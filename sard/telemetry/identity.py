"""sard's MAVLink identity: the vehicle's system id, sard's own component, sard's own status.

A companion computer is a component *of the vehicle it flies on*: its system id is the
autopilot's, its component id its own (191, MAV_COMP_ID_ONBOARD_COMPUTER, unless configured:
``telemetry.component_id``). MAVSDK's companion preset is 1/195 whatever the vehicle, so in a
fleet every sard was "vehicle 1" at the ground station, and two MAVSDK companions on one link
answered each other's acks and mission handshakes. MAVSDK 4 takes its ids once, when the
``Mavsdk`` instance is made (``Configuration.create_manual``); the Python binding has no way to
change them later. So sard learns the vehicle's system id *before* it makes MAVSDK:

sard owns every link's socket or stream (UDP: `sard.telemetry.udplink`; TCP and serial:
`sard.telemetry.streamlink`), so its frames go to `Discovery` until an autopilot's HEARTBEAT
(``autopilot`` ≠ MAV_AUTOPILOT_INVALID, ``type`` ≠ GCS) arrives; then MAVSDK is made as <that
system>/<component> and the bytes with the heartbeat are its first input. Nothing of MAVSDK's
leaves before that. On ``udpout`` the other end (a router's server endpoint, MAVProxy's
``udpin`` output) may wait to hear from sard first, so until then sard announces itself once a
second with a HEARTBEAT as `ANNOUNCE_SYSTEM_ID`/<component>.

HEARTBEAT ``system_status``: MAVSDK 4 sends the heartbeat itself once a system is connected
(whatever ``always_send_heartbeats`` says) with ``system_status`` 0 (MAV_STATE_UNINIT), and its C
API has no setter. A second heartbeat of sard's own from the same component would contradict
it every other second, so `HeartbeatStatus` rewrites the status byte of MAVSDK's own
HEARTBEAT on its way out (and its CRC): one heartbeat, MAVSDK's sequence numbers, sard's status
(STANDBY while starting, ACTIVE when healthy, CRITICAL when not; the daemon sets it).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import structlog
from mavsdk.asyncio import Configuration, Mavsdk, System
from pymavlink.dialects.v20 import common as mavlink

from sard.telemetry.seqloss import crc, frames

log = structlog.get_logger("sard.telemetry")

ANNOUNCE_SYSTEM_ID = 1
"""The system id sard uses before any autopilot is heard (MAVLink's default vehicle)."""
ANNOUNCE_EVERY_S = 1.0
HEARTBEAT = 0
_AUTOPILOT_AT, _TYPE_AT, _STATUS_AT = 5, 4, 7
"""Byte offsets in HEARTBEAT's payload (custom_mode, type, autopilot, base_mode, system_status)."""
MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18

MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5


@dataclass(frozen=True, slots=True)
class Identity:
    """Who sard is on the link: the vehicle's system id and sard's component id."""

    system_id: int
    component_id: int

    def __str__(self) -> str:
        return f"{self.system_id}/{self.component_id}"


def make_mavsdk(identity: Identity) -> Mavsdk:
    """A MAVSDK instance that sends everything as ``identity`` (heartbeats included)."""
    config = Configuration.create_manual(identity.system_id, identity.component_id, True)
    return Mavsdk(config)


def autopilot_system_id(data: bytes) -> int | None:
    """The system id of the first autopilot HEARTBEAT in one datagram, else None."""
    for f in frames(data):
        if f.msgid != HEARTBEAT:
            continue
        payload = data[f.payload : f.payload + f.length].ljust(9, b"\0")  # MAVLink 2 trims zeros
        if payload[_AUTOPILOT_AT] != MAV_AUTOPILOT_INVALID and payload[_TYPE_AT] != MAV_TYPE_GCS:
            return f.system
    return None


class HeartbeatStatus:
    """Sets ``system_status`` in the HEARTBEATs MAVSDK sends as ``identity`` (see the module).

    `rewrite` runs on MAVSDK's thread; `status` is a plain int set from the event loop.
    """

    def __init__(self, status: int = MAV_STATE_STANDBY) -> None:
        self.identity: Identity | None = None
        """Whose heartbeats to rewrite: none until the autopilot was heard."""
        self.status = status

    def rewrite(self, data: bytes) -> bytes:
        """``data`` with the status byte (and CRC) of each of sard's own unsigned heartbeats
        set; anything else unchanged."""
        me = self.identity
        if me is None:
            return data
        out: bytearray | None = None
        for f in frames(data):
            own = (f.system, f.component) == (me.system_id, me.component_id)
            if f.msgid != HEARTBEAT or not own or f.signed or f.length <= _STATUS_AT:
                continue
            if data[f.payload + _STATUS_AT] == self.status:
                continue
            out = bytearray(data) if out is None else out
            out[f.payload + _STATUS_AT] = self.status
            end = f.payload + f.length
            out[end : end + 2] = crc(bytes(out[f.start + 1 : end]), HEARTBEAT).to_bytes(2, "little")
        return data if out is None else bytes(out)


class Discovery:
    """Watches a link's frames for the autopilot's heartbeat, before MAVSDK exists."""

    def __init__(self, component_id: int) -> None:
        self.component_id = component_id
        self.first: bytes | None = None
        """The datagram with the autopilot's heartbeat: MAVSDK's first input."""
        self._found: asyncio.Future[int] = asyncio.get_running_loop().create_future()

    def receive(self, data: bytes) -> None:
        """The link's receive callback until MAVSDK takes over (on the event loop)."""
        if self._found.done():
            return
        system_id = autopilot_system_id(data)
        if system_id is not None:
            self.first = data
            self._found.set_result(system_id)

    async def identity(self, announce: Callable[[bytes], None] | None = None) -> Identity:
        """Until an autopilot heartbeat arrived; with ``announce`` (``udpout``), send sard's own
        heartbeat through it once a second meanwhile."""
        if announce is None:
            return Identity(await self._found, self.component_id)
        mav = mavlink.MAVLink(None, srcSystem=ANNOUNCE_SYSTEM_ID, srcComponent=self.component_id)
        while not self._found.done():
            beat = mav.heartbeat_encode(
                MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_STANDBY
            )
            announce(beat.pack(mav))
            try:
                await asyncio.wait_for(asyncio.shield(self._found), ANNOUNCE_EVERY_S)
            except TimeoutError:
                continue
        return Identity(self._found.result(), self.component_id)


class RawLink(Protocol):
    """What MAVSDK's ``raw://`` connection is fed by: sard's UDP socket or byte stream."""

    def send(self, data: bytes) -> None: ...
    def deliver_to(self, receive: Callable[[bytes], None]) -> None: ...


async def raw_mavsdk(
    link: RawLink, identity: Identity, heartbeat: HeartbeatStatus, first: bytes | None
) -> Mavsdk:
    """MAVSDK as ``identity`` on a ``raw://`` connection fed by ``link``: what it sends leaves
    through ``heartbeat`` (`HeartbeatStatus.rewrite`, now for ``identity``); ``first`` (the
    discovery's datagram) is its first input."""
    heartbeat.identity = identity
    mavsdk = make_mavsdk(identity)
    try:
        await mavsdk.add_any_connection("raw://")
        raw = mavsdk._mavsdk  # the wrapper's synchronous binding: the raw-bytes calls live there
        raw.subscribe_raw_bytes_to_be_sent(lambda data: link.send(heartbeat.rewrite(data)))
        link.deliver_to(raw.pass_received_raw_bytes)
        if first is not None:
            raw.pass_received_raw_bytes(first)
    except BaseException:
        mavsdk.destroy()
        raise
    return mavsdk


async def first_autopilot(mavsdk: Mavsdk, url: str, timeout_s: float) -> System:
    """MAVSDK's first autopilot; a warning every ``timeout_s`` while none is heard."""
    system: System | None = None
    while system is None:
        system = await mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            log.warning("link_waiting", url=url, waited_s=timeout_s)
    return system
