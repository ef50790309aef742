"""The daemon's local HTTP endpoint: `/healthz` (JSON report) and `/metrics` (Prometheus).

It binds loopback only (the config refuses anything else): health and metrics are for the
companion computer and an operator's SSH tunnel, not for the radio link.

Connections are bounded (`MAX_CONNECTIONS`, nginx's ``worker_connections`` habit): a new one
past the limit closes the oldest, so a scrape always gets in and a flood cannot take the
process's file descriptors from the camera (1,100 idle connections under systemd's default
1,024-fd limit once kept the camera offline 68 s). A connection that sends nothing for
`IDLE_S` is closed (slowloris; aiohttp itself times out only idle keep-alives).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any, cast

from aiohttp import web

from sard.health.metrics import Metrics
from sard.health.report import HealthReport

LOOPBACK = frozenset({"127.0.0.1", "::1", "localhost"})
MAX_CONNECTIONS = 32
IDLE_S = 10.0


class ConnectionGate:
    """Counts the endpoint's open connections and holds them to ``limit`` (see the module doc)."""

    def __init__(self, limit: int = MAX_CONNECTIONS, idle_s: float = IDLE_S) -> None:
        self.limit = limit
        self.idle_s = idle_s
        self.open: dict[_Gated, None] = {}
        """Oldest first (dicts keep insertion order)."""
        self.evicted = 0
        self.timed_out = 0

    def wrap(self, inner: asyncio.Protocol) -> _Gated:
        return _Gated(inner, self)


class _Gated(asyncio.Protocol):
    """Forwards to aiohttp's request handler; registers with the gate, times out silence."""

    def __init__(self, inner: asyncio.Protocol, gate: ConnectionGate) -> None:
        self._inner = inner
        self._gate = gate
        self._transport: asyncio.Transport | None = None
        self._heard = time.monotonic()
        self._timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = cast(asyncio.Transport, transport)
        gate = self._gate
        while len(gate.open) >= gate.limit:
            oldest = next(iter(gate.open))
            gate.open.pop(oldest)
            gate.evicted += 1
            oldest.close()
        gate.open[self] = None
        self._timer = asyncio.get_running_loop().call_later(gate.idle_s, self._check_idle)
        self._inner.connection_made(transport)

    def data_received(self, data: bytes) -> None:
        self._heard = time.monotonic()
        self._inner.data_received(data)

    def eof_received(self) -> bool | None:
        return self._inner.eof_received()

    def pause_writing(self) -> None:
        self._inner.pause_writing()

    def resume_writing(self) -> None:
        self._inner.resume_writing()

    def connection_lost(self, exc: Exception | None) -> None:
        self._gate.open.pop(self, None)
        if self._timer is not None:
            self._timer.cancel()
        self._inner.connection_lost(exc)

    def _check_idle(self) -> None:
        quiet = time.monotonic() - self._heard
        if quiet >= self._gate.idle_s:
            self._gate.timed_out += 1
            self.close()
        else:
            loop = asyncio.get_running_loop()
            self._timer = loop.call_later(self._gate.idle_s - quiet, self._check_idle)

    def close(self) -> None:
        if self._transport is not None and not self._transport.is_closing():
            self._transport.close()


def make_app(report: Callable[[], HealthReport], metrics: Metrics) -> web.Application:
    async def healthz(_request: web.Request) -> web.Response:
        current = report()
        return web.json_response(current.to_json(), status=200 if current.healthy else 503)

    async def metrics_view(_request: web.Request) -> web.Response:
        # off the loop: the process collector reads /proc and a large registry takes a while
        body = await asyncio.to_thread(metrics.render)
        return web.Response(body=body, content_type="text/plain", charset="utf-8")

    app = web.Application()
    app.router.add_get("/healthz", healthz)
    app.router.add_get("/metrics", metrics_view)
    return app


@asynccontextmanager
async def serve_health(
    report: Callable[[], HealthReport],
    metrics: Metrics,
    host: str,
    port: int,
    *,
    gate: ConnectionGate | None = None,
) -> AsyncIterator[int]:
    """Serve until the context exits; yields the bound port (useful with ``port=0``)."""
    if host not in LOOPBACK:
        raise ValueError(f"health endpoint must bind loopback, not {host!r}")
    gate = gate or ConnectionGate()
    runner = web.AppRunner(make_app(report, metrics), access_log=None, keepalive_timeout=IDLE_S)
    await runner.setup()
    handler: Any = runner.server  # aiohttp's protocol factory
    server: asyncio.Server | None = None
    try:
        server = await asyncio.get_running_loop().create_server(
            lambda: gate.wrap(handler()), host, port, backlog=128
        )
        yield int(server.sockets[0].getsockname()[1])
    finally:
        if server is not None:
            server.close()
        await runner.cleanup()
        if server is not None:
            await server.wait_closed()
