"""A UDP relay between the autopilot and sard that can lose packets: the link faults of a radio.

    proxy = UdpProxy(sard_port).start()          # the autopilot sends to proxy.port
    proxy.drop_fraction = 0.2                    # both directions, counted
    proxy.blackhole(5.0)                         # nothing passes for 5 s

The autopilot side is whoever sent to ``proxy.port`` last; sard's replies go back there. Every
datagram is counted as forwarded or dropped per direction, so tests and benchmarks know the
true loss. Loopback only; one daemon thread, stopped by `stop` / the context manager.
"""

from __future__ import annotations

import random
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field


@dataclass
class Direction:
    forwarded: int = 0
    dropped: int = 0

    @property
    def loss(self) -> float:
        total = self.forwarded + self.dropped
        return self.dropped / total if total else 0.0


@dataclass
class ProxyStats:
    up: Direction = field(default_factory=Direction)
    """autopilot → sard"""
    down: Direction = field(default_factory=Direction)
    """sard → autopilot"""


class UdpProxy:
    def __init__(self, sard_port: int, *, seed: int = 0, host: str = "127.0.0.1") -> None:
        if host not in ("127.0.0.1", "localhost"):
            raise ValueError("the proxy relays on loopback only")
        self._sard = (host, sard_port)
        self._rng = random.Random(seed)
        self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._front.bind((host, 0))
        self._back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._back.bind((host, 0))
        self.port = int(self._front.getsockname()[1])
        self._autopilot: tuple[str, int] | None = None
        self.drop_fraction = 0.0
        self._blackhole_until = 0.0
        self.stats = ProxyStats()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def blackhole(self, seconds: float) -> None:
        """Drop everything, both ways, for ``seconds``."""
        self._blackhole_until = time.monotonic() + seconds

    def reset_stats(self) -> None:
        self.stats = ProxyStats()

    def start(self) -> UdpProxy:
        self._thread = threading.Thread(target=self._run, name="sitl-udp-proxy", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        self._front.close()
        self._back.close()

    def __enter__(self) -> UdpProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _lose(self, way: Direction) -> bool:
        lost = time.monotonic() < self._blackhole_until or (
            self.drop_fraction > 0 and self._rng.random() < self.drop_fraction
        )
        if lost:
            way.dropped += 1
        else:
            way.forwarded += 1
        return lost

    def _run(self) -> None:
        with selectors.DefaultSelector() as sel:
            sel.register(self._front, selectors.EVENT_READ)
            sel.register(self._back, selectors.EVENT_READ)
            while not self._stop.is_set():
                for key, _ in sel.select(timeout=0.1):
                    sock = key.fileobj
                    try:
                        data, addr = sock.recvfrom(65535)  # type: ignore[union-attr]
                    except OSError:
                        continue
                    try:
                        if sock is self._front:
                            self._autopilot = addr
                            if not self._lose(self.stats.up):
                                self._back.sendto(data, self._sard)
                        elif self._autopilot is not None and not self._lose(self.stats.down):
                            self._front.sendto(data, self._autopilot)
                    except OSError:
                        pass  # the peer is gone (a reboot): like a radio, drop it
