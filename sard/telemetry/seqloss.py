"""MAVLink packet loss from sequence-number gaps, as a ground station counts it.

MAVSDK 4 parses the link but does not hand its sequence numbers to Python. With forwarding
switched on, it re-sends every message it accepted, byte for byte (sequence number included),
to a second connection: a UDP socket on 127.0.0.1 that `LossListener` reads. Only messages
that passed MAVSDK's CRC check arrive there, so reading the header fields is enough.

Each sending component (system id, component id) has its own 8-bit counter (QGroundControl and
mavlink-router count the same way). A gap of ``g`` between consecutive messages means ``g``
were lost. After a silence longer than ``resync_s`` (link down, reboot: the counter restarts)
the next message starts a new run instead of counting the gap: outages are reported as link
down, not as packet loss. Messages from sard's own MAVSDK identity (its heartbeats and
commands, which come back on the side socket too) are ignored.

MAVSDK does not forward a message addressed only to itself (a COMMAND_ACK, a MISSION_REQUEST
for sard's upload): those leave a gap on the side socket although they arrived. The hub counts
them through MAVSDK's MavlinkDirect subscription (`SequenceLoss.add_kept`), and each one
cancels one gap. MAVSDK's own requests when an autopilot appears are answered before that
subscription can exist, so the hub starts counting `WARM_UP_S` after the first connection and
reports no loss figures before then.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, cast

import structlog

log = structlog.get_logger("sard.telemetry")

OWN_SOURCE = (1, 195)
"""(system, component) MAVSDK uses for a companion computer: sard's own messages."""

WARM_UP_S = 2.0
"""Counting starts this long after the autopilot first appears (see the module doc)."""

_V1, _V2 = 0xFE, 0xFD
_SIGNED = 0x01


def frame_headers(data: bytes) -> Iterator[tuple[int, int, int]]:
    """``(system, component, seq)`` of every MAVLink v1/v2 frame in one datagram, in order.

    Stops at the first byte that does not start a frame or at a truncated frame.
    """
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == _V2 and i + 10 <= n:
            length, flags = data[i + 1], data[i + 2]
            seq, sysid, compid = data[i + 4], data[i + 5], data[i + 6]
            size = 10 + length + 2 + (13 if flags & _SIGNED else 0)
        elif magic == _V1 and i + 6 <= n:
            length = data[i + 1]
            seq, sysid, compid = data[i + 2], data[i + 3], data[i + 4]
            size = 6 + length + 2
        else:
            return
        if i + size > n:
            return
        yield sysid, compid, seq
        i += size


@dataclass(frozen=True, slots=True)
class LossStats:
    received: int
    lost: int
    window_received: int
    window_lost: int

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
    """Counts received and lost messages per sending component; see the module doc."""

    def __init__(
        self,
        *,
        resync_s: float = 1.0,
        window_s: int = 60,
        ignore: frozenset[tuple[int, int]] = frozenset({OWN_SOURCE}),
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (math.isfinite(resync_s) and resync_s > 0) or window_s < 1:
            raise ValueError("resync_s must be > 0 and window_s ≥ 1")
        self.resync_s = resync_s
        self.window_s = window_s
        self._ignore = ignore
        self._clock = clock
        self._last: dict[tuple[int, int], tuple[int, float]] = {}
        self.received = 0
        self.gaps = 0
        self.kept = 0
        self._buckets: deque[list[int]] = deque()
        """[second, forwarded, gaps, kept] per second of the window, oldest first."""

    def add(self, system: int, component: int, seq: int) -> None:
        key = (system, component)
        if key in self._ignore:
            return
        now = self._clock()
        last = self._last.get(key)
        gap = 0
        if last is not None and now - last[1] <= self.resync_s:
            gap = (seq - last[0] - 1) % 256
        self._last[key] = (seq, now)
        self.received += 1
        self.gaps += gap
        bucket = self._bucket(now)
        bucket[1] += 1
        bucket[2] += gap

    def restart(self) -> None:
        """Forget the counts (not the last sequence numbers): counting starts now."""
        self.received = self.gaps = self.kept = 0
        self._buckets.clear()

    def add_kept(self) -> None:
        """One message MAVSDK received but kept (addressed to sard): it fills one gap."""
        self.kept += 1
        self._bucket(self._clock())[3] += 1

    @property
    def lost(self) -> int:
        return max(0, self.gaps - self.kept)

    def _bucket(self, now: float) -> list[int]:
        second = int(now)
        if not self._buckets or self._buckets[-1][0] != second:
            self._buckets.append([second, 0, 0, 0])
            self._expire(second)
        return self._buckets[-1]

    def _expire(self, second: int) -> None:
        while self._buckets and self._buckets[0][0] <= second - self.window_s:
            self._buckets.popleft()

    def stats(self) -> LossStats:
        self._expire(int(self._clock()))
        kept = sum(b[3] for b in self._buckets)
        return LossStats(
            self.received + self.kept,
            self.lost,
            sum(b[1] for b in self._buckets) + kept,
            max(0, sum(b[2] for b in self._buckets) - kept),
        )


class LossListener(asyncio.DatagramProtocol):
    """Feeds `SequenceLoss` from the datagrams MAVSDK forwards to the side socket."""

    def __init__(self, counter: SequenceLoss) -> None:
        self.counter = counter
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # the selector loop's datagram transport does not subclass DatagramTransport (3.11)
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        for system, component, seq in frame_headers(data):
            self.counter.add(system, component, seq)

    def error_received(self, exc: Exception) -> None:
        log.debug("link_loss_socket_error", error=str(exc))

    @property
    def port(self) -> int:
        assert self.transport is not None
        return int(self.transport.get_extra_info("sockname")[1])

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


async def open_listener(counter: SequenceLoss) -> LossListener:
    """Bind the side socket on 127.0.0.1 (an ephemeral port: `LossListener.port`)."""
    loop = asyncio.get_running_loop()
    _, protocol = await loop.create_datagram_endpoint(
        lambda: LossListener(counter), local_addr=("127.0.0.1", 0)
    )
    return protocol
