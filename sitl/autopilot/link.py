"""The fake autopilot's radio: one wire (`sitl.autopilot.wire`), MAVLink framing, and loss
"in the air".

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
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl.autopilot.faults import Faults
from sitl.autopilot.wire import Wire, make_wire, parse_url

Handler = Callable[[Any, float, tuple[int, int]], None]
"""What reacts to a received message: (message, arrival `time.monotonic()`, sender's
(system, component)) → None; each part of the fake lists its own by MAVLink type name."""


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now (one per test)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class Link:
    """A non-blocking wire that speaks MAVLink 2 as ``mav``'s system, under ``faults``."""

    def __init__(self, connect: str, mav: mav2.MAVLink, faults: Faults) -> None:
        self.scheme, self.host, _ = parse_url(connect)
        self._wire: Wire = make_wire(connect)[1]
        self._mav = mav
        self._faults = faults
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
        self._wire.open()

    def close(self) -> None:
        self._wire.close()

    def reopen(self) -> None:
        """A rebooted autopilot: the old wire goes, a new one (UDP: a new source port; a pty:
        a new device behind the same link; TCP: the connection dropped)."""
        self._held.clear()
        self._wire.close()
        self._wire.open()

    @property
    def port(self) -> int:
        """The port (``tcpin`` with port 0: the one it listens on); 0 for a pty."""
        return self._wire.port

    @property
    def source_port(self) -> int:
        return self._wire.source_port

    def send(self, msg: Any, src_comp: int = 1) -> None:
        """Frame ``msg`` as component ``src_comp`` and send it, unless the air loses it."""
        now = time.monotonic()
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
        if self._wire.send(data):
            self.sent += 1

    def send_raw(self, data: bytes) -> bool:
        """Send ``data`` as is to the peer (fuzzing: a garbled radio link), bypassing the
        faults. False when the wire's buffer is full or there is no peer yet."""
        return self._wire.send(data)

    def wait(self, timeout_s: float) -> bool:
        """Whether bytes are waiting, after at most ``timeout_s`` (no wire: a 10 ms nap)."""
        fds = self._wire.fds()
        if not fds:
            time.sleep(min(timeout_s, 0.01))
            return False
        ready, _, _ = select.select(fds, [], [], timeout_s)
        return bool(ready)

    def receive(self) -> Iterator[tuple[Any, float]]:
        """Each message waiting on the wire with its arrival time, until none is left; bytes
        the air loses or that do not parse are skipped."""
        for data in self._wire.receive():
            now = time.monotonic()
            if self._faults.lost(now):
                continue
            try:
                msgs = self._mav.parse_buffer(data) or []
            except mav2.MAVError:
                continue
            for msg in msgs:
                self.received += 1
                self.heard = True
                yield msg, now
