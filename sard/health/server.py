"""The daemon's local HTTP endpoint: `/healthz` (JSON report) and `/metrics` (Prometheus).

It binds loopback only (the config refuses anything else): health and metrics are for the
companion computer and an operator's SSH tunnel, not for the radio link.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

from aiohttp import web

from sard.health.metrics import Metrics
from sard.health.report import HealthReport

LOOPBACK = frozenset({"127.0.0.1", "::1", "localhost"})


def make_app(report: Callable[[], HealthReport], metrics: Metrics) -> web.Application:
    async def healthz(_request: web.Request) -> web.Response:
        current = report()
        return web.json_response(current.to_json(), status=200 if current.healthy else 503)

    async def metrics_view(_request: web.Request) -> web.Response:
        return web.Response(body=metrics.render(), content_type="text/plain", charset="utf-8")

    app = web.Application()
    app.router.add_get("/healthz", healthz)
    app.router.add_get("/metrics", metrics_view)
    return app


@asynccontextmanager
async def serve_health(
    report: Callable[[], HealthReport], metrics: Metrics, host: str, port: int
) -> AsyncIterator[int]:
    """Serve until the context exits; yields the bound port (useful with ``port=0``)."""
    if host not in LOOPBACK:
        raise ValueError(f"health endpoint must bind loopback, not {host!r}")
    runner = web.AppRunner(make_app(report, metrics), access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    try:
        await site.start()
        yield int(runner.addresses[0][1])
    finally:
        await runner.cleanup()
