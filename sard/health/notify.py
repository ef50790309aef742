"""The systemd notify protocol (sd_notify), spoken directly over the `$NOTIFY_SOCKET` datagram.

sard sends ``READY=1`` only once the link, the first frame and the model are up, ``WATCHDOG=1``
only while frames are actually being processed (progress, not mere liveness), ``STATUS=`` as a
one-line summary and ``STOPPING=1`` on shutdown. Without ``$NOTIFY_SOCKET`` every call is a no-op.
"""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import Callable

import structlog

log = structlog.get_logger(__name__)


class Notifier:
    """A non-blocking sd_notify client."""

    def __init__(self, address: str | None = None, watchdog_usec: int | None = None) -> None:
        addr = address if address is not None else os.environ.get("NOTIFY_SOCKET")
        if addr and addr.startswith("@"):
            addr = "\0" + addr[1:]  # abstract namespace
        self._address = addr or None
        usec = watchdog_usec
        if usec is None:
            raw = os.environ.get("WATCHDOG_USEC", "")
            usec = int(raw) if raw.isdigit() else 0
        self.watchdog_interval_s = usec / 1e6 / 2 if usec > 0 else 0.0
        self._sock: socket.socket | None = None

    @property
    def enabled(self) -> bool:
        return self._address is not None

    def send(self, *fields: str) -> bool:
        """Send one notification; errors are logged, never raised (systemd may be gone)."""
        if self._address is None:
            return False
        if self._sock is None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)
        try:
            self._sock.sendto("\n".join(fields).encode(), self._address)
        except OSError as err:
            log.warning("sd_notify_failed", error=str(err))
            return False
        return True

    def ready(self, status: str) -> bool:
        return self.send("READY=1", f"STATUS={status}")

    def status(self, status: str) -> bool:
        return self.send(f"STATUS={status}")

    def watchdog(self) -> bool:
        return self.send("WATCHDOG=1")

    def stopping(self, status: str = "stopping") -> bool:
        return self.send("STOPPING=1", f"STATUS={status}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


async def watchdog_on_progress(
    notifier: Notifier, progress: Callable[[], int], interval_s: float | None = None
) -> None:
    """Ping the watchdog every interval, but only if ``progress()`` advanced since the last ping.

    If frames stop being processed the pings stop, and systemd restarts the service after
    ``WatchdogSec`` — a hung pipeline is caught even though the event loop is still alive.
    """
    interval = interval_s if interval_s is not None else notifier.watchdog_interval_s
    if interval <= 0:
        return
    last = progress()
    while True:
        await asyncio.sleep(interval)
        now = progress()
        if now != last:
            notifier.watchdog()
            last = now
