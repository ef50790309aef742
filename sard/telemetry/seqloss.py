"""MAVLink packet loss from sequence-number gaps, as a ground station counts it.

MAVSDK 4 parses the link but does not hand its sequence numbers to Python, so sard owns the
link's socket (`sard.telemetry.udplink`) and reads every datagram's frame headers before it
passes the bytes to MAVSDK's ``raw://`` connection. Only frames whose CRC checks (MAVLink's
X.25 with the message's CRC_EXTRA, as MAVSDK checks them) are counted, so junk and fuzz on the
port cannot move the figures.

Each sending component (system id, component id) has its own 8-bit counter (QGroundControl and
mavlink-router count the same way). A gap of ``g`` between consecutive messages means ``g``
were lost. A sequence number equal to the last one, or up to `LATE_WINDOW` behind it, is a
duplicate or a late datagram (a relay that duplicates or reorders), counted as such and never
as 255 lost. After a silence longer than ``resync_s`` (link down, reboot: the counter
restarts) the next message starts a new run instead of counting the gap: outages are reported
as link down, not as packet loss. Messages from sard's own identity (the vehicle's system id,
sard's component: a router that echoes them back) are ignored once the hub knows it (`ignore`).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import NamedTuple

from pymavlink.dialects.v20.ardupilotmega import mavlink_map
from pymavlink.generator.mavcrc import x25crc

LATE_WINDOW = 64
"""A sequence number this far behind the last one is a duplicate or late, not 190+ lost."""

_V1, _V2 = 0xFE, 0xFD
_SIGNED = 0x01


class Frame(NamedTuple):
    """Where one CRC-valid MAVLink frame lies in a datagram, and who sent it."""

    system: int
    component: int
    seq: int
    msgid: int
    start: int
    """Offset of the frame's magic byte."""
    payload: int
    """Offset of its payload; the CRC follows ``length`` bytes later."""
    length: int
    signed: bool

    @property
    def end(self) -> int:
        """Offset just past the frame (its CRC and any signature)."""
        return self.payload + self.length + 2 + (SIGNATURE if self.signed else 0)


SIGNATURE = 13
"""Bytes of a MAVLink 2 signature, after the CRC of a frame whose incompat flag 0x01 is set."""
MAX_FRAME = 10 + 255 + 2 + SIGNATURE
"""The longest MAVLink frame: a v2 header, a 255-byte payload, the CRC and a signature (280)."""


def frame_at(data: bytes | bytearray, i: int) -> Frame | int:
    """The CRC-valid MAVLink v1/v2 frame whose magic byte is ``data[i]``; else how many more
    bytes it would take to tell (a truncated frame, > 0), or 0: not a frame there (another
    byte, a bad CRC, a message id MAVLink does not have)."""
    n = len(data)
    magic = data[i]
    if magic == _V2:
        if i + 10 > n:
            return i + 10 - n
        length, flags = data[i + 1], data[i + 2]
        seq, sysid, compid = data[i + 4], data[i + 5], data[i + 6]
        msgid = int.from_bytes(data[i + 7 : i + 10], "little")
        header, tail = 10, 2 + (SIGNATURE if flags & _SIGNED else 0)
    elif magic == _V1:
        if i + 6 > n:
            return i + 6 - n
        length = data[i + 1]
        seq, sysid, compid, msgid = data[i + 2], data[i + 3], data[i + 4], data[i + 5]
        header, tail = 6, 2
    else:
        return 0
    end = i + header + length
    if end + tail > n:
        return end + tail - n
    if not _crc_ok(bytes(data[i + 1 : end]), msgid, bytes(data[end : end + 2])):
        return 0
    return Frame(sysid, compid, seq, msgid, i, i + header, length, tail > 2)


def frames(data: bytes) -> Iterator[Frame]:
    """Every CRC-valid MAVLink v1/v2 frame in one datagram.

    Stops at the first byte that does not start a frame, at a truncated frame, and at a frame
    whose CRC (or message id) is not a known MAVLink message's.
    """
    i, n = 0, len(data)
    while i < n:
        frame = frame_at(data, i)
        if isinstance(frame, int):
            return
        yield frame
        i = frame.end


def frame_headers(data: bytes) -> Iterator[tuple[int, int, int]]:
    """``(system, component, seq)`` of every CRC-valid frame in one datagram (`frames`)."""
    for f in frames(data):
        yield f.system, f.component, f.seq


def crc(covered: bytes, msgid: int) -> int:
    """MAVLink's X.25 CRC of a frame's bytes after the magic, with the message's CRC_EXTRA."""
    check = x25crc(covered)
    check.accumulate(bytes((mavlink_map[msgid].crc_extra,)))
    return int(check.crc)


def _crc_ok(covered: bytes, msgid: int, sent: bytes) -> bool:
    return msgid in mavlink_map and crc(covered, msgid) == int.from_bytes(sent, "little")


@dataclass(frozen=True, slots=True)
class LossStats:
    received: int
    lost: int
    window_received: int
    window_lost: int
    duplicates: int = 0
    """Frames that repeated a recent sequence number (duplicated or late), since the start."""

    @property
    def loss(self) -> float | None:
        """Lost fraction since the start, ``None`` before anything could be counted."""
        total = self.received + self.lost
        return self.lost / total if total else None

    @property
    def window_loss(self) -> float | None:
        """Lost fraction over the recent window (`SequenceLoss.window_s`)."""
        total = self.window_received + self.window_lost
        return self.window_lost / total if total else None


class SequenceLoss:
    """Counts received, lost and duplicated messages per sending component; see the module doc."""

    def __init__(
        self,
        *,
        resync_s: float = 1.0,
        window_s: int = 60,
        ignore: frozenset[tuple[int, int]] = frozenset(),
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (math.isfinite(resync_s) and resync_s > 0) or window_s < 1:
            raise ValueError("resync_s must be > 0 and window_s ≥ 1")
        self.resync_s = resync_s
        self.window_s = window_s
        self._ignore = set(ignore)
        self._clock = clock
        self._last: dict[tuple[int, int], tuple[int, float]] = {}
        self.received = 0
        self.lost = 0
        self.duplicates = 0
        self._buckets: deque[list[int]] = deque()
        """[second, received, lost] per second of the window, oldest first."""

    def ignore(self, system: int, component: int) -> None:
        """Count nothing from this sender: sard's own identity (`sard.telemetry.identity`),
        known once the autopilot's heartbeat has given the system id."""
        self._ignore.add((system, component))

    def add(self, system: int, component: int, seq: int) -> None:
        key = (system, component)
        if key in self._ignore:
            return
        now = self._clock()
        last = self._last.get(key)
        gap = 0
        if last is not None and now - last[1] <= self.resync_s:
            step = (seq - last[0]) % 256
            if step == 0 or step > 256 - LATE_WINDOW:
                self.duplicates += 1  # neither received anew nor lost; the run goes on
                self._last[key] = (last[0], now)
                return
            gap = step - 1
        self._last[key] = (seq, now)
        self.received += 1
        self.lost += gap
        bucket = self._bucket(now)
        bucket[1] += 1
        bucket[2] += gap

    def _bucket(self, now: float) -> list[int]:
        second = int(now)
        if not self._buckets or self._buckets[-1][0] != second:
            self._buckets.append([second, 0, 0])
            self._expire(second)
        return self._buckets[-1]

    def _expire(self, second: int) -> None:
        while self._buckets and self._buckets[0][0] <= second - self.window_s:
            self._buckets.popleft()

    def stats(self) -> LossStats:
        self._expire(int(self._clock()))
        return LossStats(
            self.received,
            self.lost,
            sum(b[1] for b in self._buckets),
            sum(b[2] for b in self._buckets),
            self.duplicates,
        )
