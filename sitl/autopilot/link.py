"""The fake autopilot's radio: one UDP socket, MAVLink framing, and loss "in the air".

Everything that crosses the wire goes through `Link`, so this is the one place that numbers
frames (a sequence counter per component, as a real autopilot keeps), drops them for the
`faults` (both directions), holds them back for a transport delay and jitter (`delay_s`,
`jitter_s`: what sard's clock model must see through) and counts what was sent, lost and
received: the truth a test compares sard's loss figures against.
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import time
from collections.abc import Callable, Iterator
from typing import Any, Literal

from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl.autopilot.faults import Faults

Scheme = Literal["udpout", "udpin"]

Handler = Callable[[Any, float, tuple[int, int]], None]
"""What reacts to a received message: (message, arrival `time.monotonic()`, sender's
(system, component)) → None; each part of the fake lists its own by MAVLink type name."""


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now (one per test)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def parse_url(url: str) -> tuple[Scheme, str, int]:
    """``udpout://HOST:PORT`` (send to a listening GCS) or ``udpin://HOST:PORT`` (listen; the
    first sender becomes the peer); ``scheme:HOST:PORT`` works too. `ValueError` otherwise."""
    schemes: tuple[Scheme, ...] = ("udpout", "udpin")
    for scheme in schemes:
        for sep in ("://", ":"):
            prefix = scheme + sep
            if url.startswith(prefix):
                host, _, port = url[len(prefix) :].rpartition(":")
                if not port.isdigit():
                    break
                return scheme, host or "127.0.0.1", int(port)
    raise ValueError(f"unsupported connection {url!r}: use udpout://HOST:PORT or udpin://HOST:PORT")


class Link:
    """A non-blocking UDP socket that speaks MAVLink 2 as ``mav``'s system, under ``faults``."""

    def __init__(self, connect: str, mav: mav2.MAVLink, faults: Faults) -> None:
        self.scheme, self.host, self.port = parse_url(connect)
        self._mav = mav
        self._faults = faults
        self._sock: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._seqs: dict[int, int] = {}
        self.heard = False
        """Whether anything arrived since the (re)boot: until then heartbeats go out faster."""
        self.sent = 0
        self.dropped = 0
        """Messages lost "in the air" (drop_fraction, black-hole, silence): the truth for loss."""
        self.received = 0
        self.delay_s = 0.0
        """Every message sent waits this long "in the air" (a radio, a router, a serial queue)."""
        self.jitter_s = 0.0
        """…plus a uniform 0…jitter_s more, drawn per message: a late one may be overtaken, as
        over a radio modem or a busy router; the receiver sees both the spread and the order."""
        self._held: list[tuple[float, int, bytes]] = []
        self._rng = random.Random(1)

    def open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if self.scheme == "udpin":
            sock.bind((self.host, self.port))
            self._peer = None
        else:
            sock.bind((self.host, 0))
            self._peer = (self.host, self.port)
        sock.setblocking(False)
        self._sock = sock

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def reopen(self) -> None:
        """A rebooted autopilot: the old socket goes, a new one sends from a new port."""
        old, self._sock = self._sock, None
        self._held.clear()
        if old is not None:
            old.close()
        self.open()

    @property
    def source_port(self) -> int:
        sock = self._sock
        return sock.getsockname()[1] if sock is not None else 0

    def send(self, msg: Any, src_comp: int = 1) -> None:
        """Frame ``msg`` as component ``src_comp`` and send it, unless the air loses it."""
        now = time.monotonic()
        sock, peer = self._sock, self._peer
        if sock is None or peer is None:
            return
        # One sequence counter per component, advanced for every message sent "into the air",
        # lost or not: a receiver counts the gaps as loss, as it would from a real autopilot.
        seq = self._seqs.get(src_comp, 0)
        self._seqs[src_comp] = (seq + 1) % 256
        if self._faults.lost(now):
            self.dropped += 1
            return
        self._mav.srcComponent = src_comp
        self._mav.seq = seq
        data = msg.pack(self._mav)
        if self.delay_s > 0 or self.jitter_s > 0 or self._held:
            at = now + self.delay_s + self._rng.uniform(0.0, self.jitter_s)
            heapq.heappush(self._held, (at, self.sent + len(self._held), data))
            return
        self._sendto(data)

    def flush(self, now: float) -> None:
        """Send the delayed messages due by ``now``."""
        while self._held and self._held[0][0] <= now:
            self._sendto(heapq.heappop(self._held)[2])

    def next_held(self) -> float | None:
        """When the next delayed message is due (None: none held)."""
        return self._held[0][0] if self._held else None

    def _sendto(self, data: bytes) -> None:
        sock, peer = self._sock, self._peer
        if sock is None or peer is None:
            return
        try:
            sock.sendto(data, peer)
            self.sent += 1
        except OSError:
            pass  # nobody listening yet (ECONNREFUSED on loopback): like a radio into the void

    def send_raw(self, data: bytes) -> bool:
        """Send ``data`` as is to the peer (fuzzing: a garbled radio link), bypassing the
        faults. False when the socket's buffer is full or there is no peer yet."""
        sock, peer = self._sock, self._peer
        if sock is None or peer is None:
            return False
        try:
            sock.sendto(data, peer)
        except OSError:  # BlockingIOError included
            return False
        return True

    def wait(self, timeout_s: float) -> bool:
        """Whether a datagram is waiting, after at most ``timeout_s`` (no socket: a 10 ms nap)."""
        sock = self._sock
        if sock is None:
            time.sleep(0.01)
            return False
        ready, _, _ = select.select([sock], [], [], timeout_s)
        return bool(ready)

    def receive(self) -> Iterator[tuple[Any, float]]:
        """Each message waiting on the socket with its arrival time, until none is left;
        datagrams the air loses or that do not parse are skipped. A ``udpin`` link answers
        whoever sent last."""
        sock = self._sock
        if sock is None:
            return
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except BlockingIOError:
                return
            now = time.monotonic()
            if self._faults.lost(now):
                continue
            if self.scheme == "udpin":
                self._peer = addr
            try:
                msgs = self._mav.parse_buffer(data) or []
            except mav2.MAVError:
                continue
            for msg in msgs:
                self.received += 1
                self.heard = True
                yield msg, now
