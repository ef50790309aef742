"""The signals that stop `sard run` gracefully, and the run under them."""

from __future__ import annotations

import asyncio
import contextlib
import signal

from sard.errors import RuntimeFailure
from sard.service.daemon import Service

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
"""Each a graceful stop. SIGHUP too: its default (exit 129, nothing flushed) reads as a clean
exit to systemd, so `Restart=on-failure` would not restart it; sard has no reload, and a
terminal that hangs up on a foreground `sard run` should stop it cleanly."""


async def run_until_signalled(service: Service) -> None:
    """Run ``service`` with `STOP_SIGNALS` wired to a graceful stop.

    After the signal the service has ``service.stop_timeout_s`` to wind down; past that the
    stop is reported as a `RuntimeFailure` (exit 1) rather than hanging until SIGKILL.
    """
    loop = asyncio.get_running_loop()
    for sig in STOP_SIGNALS:
        loop.add_signal_handler(sig, service.stop, sig.name)
    task = asyncio.create_task(service.run(), name="service")
    stopping = asyncio.create_task(service.stopped(), name="stop signal")
    try:
        await asyncio.wait({task, stopping}, return_when=asyncio.FIRST_COMPLETED)
        if not task.done():
            deadline = service.config.service.stop_timeout_s
            try:
                await asyncio.wait_for(asyncio.shield(task), deadline)
            except TimeoutError as err:
                task.cancel()
                raise RuntimeFailure(f"service did not stop within {deadline:g} s") from err
        await task
    finally:
        stopping.cancel()
        for sig in STOP_SIGNALS:
            with contextlib.suppress(Exception):
                loop.remove_signal_handler(sig)
