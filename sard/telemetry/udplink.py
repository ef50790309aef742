"""sard's own socket for a UDP autopilot link, feeding MAVSDK's ``raw://`` connection.

MAVSDK cannot hand its sequence numbers to Python, and the earlier way to count loss (a second
MAVSDK connection with forwarding on) was a bridge to the autopilot on every interface: anyone
who reached its ephemeral port could send the autopilot a force-disarm. Now there is one socket
and one MAVLink connection, and only two things cross it: what the autopilot sends (its frame
headers counted by `SequenceLoss`, then the bytes handed to MAVSDK) and what MAVSDK itself
sends (to the autopilot, nowhere else). Nothing is ever forwarded.

- ``udpout://HOST:PORT``: a *connected* socket; the kernel drops datagrams from any other
  address.
- ``udpin://HOST:PORT``: bound to HOST:PORT. The first sender of a CRC-valid MAVLink frame
  becomes the peer (a MAVLink router's server endpoint likewise answers the address it hears
  from); while the peer is heard within `PEER_SILENCE_S`, datagrams from any other address are
  dropped, counted and logged (at most every `LOG_EVERY_S`). After that silence (an autopilot
  rebooted onto a new source port) the next valid sender becomes the peer, logged.
- A datagram over `MAX_DATAGRAM` bytes is dropped and counted (MAVLink frames are ≤ 280 bytes).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast
from urllib.parse import urlsplit

import structlog

from sard.errors import UsageError
from sard.telemetry.seqloss import SequenceLoss, frame_headers

log = structlog.get_logger("sard.telemetry")

PEER_SILENCE_S = 3.0
"""A ``udpin`` peer silent this long may be replaced by the next sender."""
MAX_DATAGRAM = 8192
LOG_EVERY_S = 10.0
UDP_SCHEMES = ("udpin", "udpout")

Addr = tuple[Any, ...]


@dataclass(frozen=True, slots=True)
class LinkCounters:
    """What the socket refused, for health and metrics."""

    peer: str | None
    peer_changes: int
    foreign: int
    """Datagrams from an address other than the peer's: dropped (a second source)."""
    foreign_from: str | None
    """The newest such address."""
    foreign_age_s: float | None
    """Seconds since the newest such datagram; ``None`` if there never was one."""
    oversized: int
    """UDP: datagrams over `MAX_DATAGRAM`, dropped."""
    junk: int = 0
    """TCP, serial: bytes that were not part of a CRC-valid frame, dropped (`streamlink`)."""
    unsent: int = 0
    """TCP, serial: MAVSDK's bytes dropped because the wire had too many waiting."""
    error: str | None = None
    """TCP, serial: why the stream is down (cannot connect, no such device); None while up."""


def is_udp(url: str) -> bool:
    """A datagram link (`UdpLink`); TCP and serial are streams (`sard.telemetry.streamlink`)."""
    return urlsplit(url).scheme in UDP_SCHEMES


def udp_endpoint(url: str) -> tuple[str, str, int] | None:
    """``(scheme, host, port)`` of a ``udpin://``/``udpout://`` URL, None for other schemes."""
    if not is_udp(url):
        return None
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError as err:
        raise UsageError(f"cannot open {url}: {err}") from None
    if port is None or not parts.hostname:
        raise UsageError(f"cannot open {url}: expected {parts.scheme}://HOST:PORT")
    return parts.scheme, parts.hostname, port


class UdpLink(asyncio.DatagramProtocol):
    """The link's socket: datagrams in → the loss counter and ``receive``; see the module doc.

    ``receive`` is MAVSDK's ``pass_received_raw_bytes``; `send` is what MAVSDK's raw-bytes
    callback calls, from any thread.
    """

    def __init__(
        self,
        scheme: str,
        receive: Callable[[bytes], None],
        counter: SequenceLoss | None,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.scheme = scheme
        self._receive = receive
        self._counter = counter
        self._clock = clock
        self._loop: asyncio.AbstractEventLoop | None = None
        self.transport: asyncio.DatagramTransport | None = None
        self._peer: Addr | None = None
        self._heard_at = -math.inf
        self._peer_changes = 0
        self._foreign = 0
        self._foreign_from: Addr | None = None
        self._foreign_at: float | None = None
        self._oversized = 0
        self._logged_at = -math.inf

    # ------------------------------------------------------------------ asyncio side
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # the selector loop's datagram transport does not subclass DatagramTransport (3.11)
        self.transport = cast(asyncio.DatagramTransport, transport)
        self._loop = asyncio.get_running_loop()
        if self.scheme == "udpout":
            self._peer = transport.get_extra_info("peername")

    def datagram_received(self, data: bytes, addr: Addr) -> None:
        now = self._clock()
        if len(data) > MAX_DATAGRAM:
            self._oversized += 1
            self._warn("link_datagram_too_large", now, addr=fmt_addr(addr), bytes=len(data))
            return
        if self.scheme == "udpin" and addr != self._peer:
            if now - self._heard_at <= PEER_SILENCE_S:
                self._foreign += 1
                self._foreign_from, self._foreign_at = addr, now
                peer = fmt_addr(self._peer)
                self._warn("link_foreign_source", now, addr=fmt_addr(addr), peer=peer)
                return
            frames = list(frame_headers(data))
            if not frames:
                return  # junk never takes the peer's place
            if self._peer is not None:
                self._peer_changes += 1
            log.info("link_peer", addr=fmt_addr(addr), previous=fmt_addr(self._peer))
            self._peer = addr
        else:
            frames = list(frame_headers(data))
        if frames:
            self._heard_at = now
            if self._counter is not None:
                for system, component, seq in frames:
                    self._counter.add(system, component, seq)
        self._receive(data)

    def error_received(self, exc: Exception) -> None:
        log.debug("link_socket_error", error=str(exc))

    def deliver_to(self, receive: Callable[[bytes], None]) -> None:
        """Hand the datagrams to ``receive`` from now on (discovery first, then MAVSDK)."""
        self._receive = receive

    # ------------------------------------------------------------------ MAVSDK side
    def send(self, data: bytes) -> None:
        """Queue MAVSDK's bytes for the peer (thread-safe; dropped before a peer is known)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # the loop closed between check and call
            loop.call_soon_threadsafe(self._send, data)

    def _send(self, data: bytes) -> None:
        if self.transport is None or self.transport.is_closing() or self._peer is None:
            return
        if self.scheme == "udpout":
            self.transport.sendto(data)
        else:
            self.transport.sendto(data, self._peer)

    # ------------------------------------------------------------------ state
    def counters(self) -> LinkCounters:
        age = None if self._foreign_at is None else self._clock() - self._foreign_at
        return LinkCounters(
            fmt_addr(self._peer), self._peer_changes, self._foreign,
            fmt_addr(self._foreign_from), age, self._oversized,
        )  # fmt: skip

    async def aclose(self) -> None:
        if self.transport is not None:
            self.transport.close()

    def _warn(self, event: str, now: float, **fields: Any) -> None:
        if now - self._logged_at >= LOG_EVERY_S:
            self._logged_at = now
            log.warning(event, foreign=self._foreign, oversized=self._oversized, **fields)


async def open_udp_link(
    url: str, receive: Callable[[bytes], None], counter: SequenceLoss | None
) -> UdpLink:
    """Bind (``udpin``) or connect (``udpout``) the link's socket; `UsageError` if it cannot."""
    endpoint = udp_endpoint(url)
    if endpoint is None:
        raise ValueError(f"not a UDP link: {url}")
    scheme, host, port = endpoint
    loop = asyncio.get_running_loop()
    where: dict[str, Any] = (
        {"local_addr": (host, port)} if scheme == "udpin" else {"remote_addr": (host, port)}
    )
    try:
        _, protocol = await loop.create_datagram_endpoint(
            lambda: UdpLink(scheme, receive, counter), **where
        )
    except OSError as err:
        raise UsageError(f"cannot open {url}: {err.strerror or err}") from None
    return protocol


def fmt_addr(addr: Addr | None) -> str | None:
    """``HOST:PORT`` of a socket address (None for none)."""
    return None if addr is None else f"{addr[0]}:{addr[1]}"
