"""Webhook down, then up: the alerts that backed off meanwhile go out at once.

Found by `benchmarks/webhook_down.py`: after a 3-min outage, 10 alerts took 171 s after the
receiver came back, because each waited out its own exponential backoff (up to
``retry_max_s`` = 300 s) although the first delivery had just proved the endpoint up.
The longer runs, Retry-After and 410 are in tests/test_alerts_delivery.py and the benchmark.
Then issue 17: what a receiver (or whatever answers at its address) can do to the sender.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import secrets
import sqlite3
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from aiohttp import web
from outbox_support import read_outbox
from pydantic import SecretStr
from structlog.contextvars import merge_contextvars
from structlog.testing import capture_logs

from sard.alerts import payload as pl
from sard.alerts.annotate import Box
from sard.alerts.geocode import NoGeocoder
from sard.alerts.service import AlertService, AlertsState, Sighting
from sard.alerts.session import new_id
from sard.alerts.state import outbox_path
from sard.config.alerts import AlertsConfig
from sitl.autopilot import wait_for
from sitl.receiver import Receiver

pytestmark = pytest.mark.fault


async def _raise(svc: AlertService) -> str:
    alert_id = await svc.raise_alert(new_id("ses", time.time()), Sighting(
        track_id=1, fix=pl.Fix(50.2944, 18.6735, 3.0), confidence=0.8, detected_at=time.time(),
        drone=pl.DronePose(50.2943, 18.6733, 275.0), detections=[Box(10, 10, 50, 90, 0.8, 1)],
        frame=np.zeros((48, 64, 3), np.uint8), model="yolox_nano sha256:5d9e2fc4a0b1",
    ))  # fmt: skip
    assert alert_id is not None
    return alert_id


class ManualClock:
    """The sender's monotonic clock and sleep, moved only by `jump`: its backoff schedule is
    then exact, whatever the machine's load."""

    def __init__(self) -> None:
        self.now = 1000.0
        self._sleepers: list[tuple[float, asyncio.Future[None]]] = []

    def __call__(self) -> float:
        return self.now

    async def sleep(self, seconds: float) -> None:
        entry = (self.now + seconds, asyncio.get_running_loop().create_future())
        self._sleepers.append(entry)
        try:
            await entry[1]
        finally:
            self._sleepers.remove(entry)

    async def jump(self) -> None:
        """Wait until the sender sleeps, then move the clock to the end of that sleep."""

        def asleep() -> list[tuple[float, asyncio.Future[None]]]:
            return [(due, fut) for due, fut in self._sleepers if not fut.done()]

        await wait_for(asleep, 10, "the sender asleep")
        due, fut = min(asleep(), key=lambda s: s[0])
        self.now = max(self.now, due)
        fut.set_result(None)


async def test_backed_off_alerts_follow_the_first_delivery(
    tmp_path: Path, record_property: Callable[[str, object], None]
) -> None:
    secret = "whsec_" + base64.b64encode(secrets.token_bytes(24)).decode()
    clock = ManualClock()
    async with Receiver(secret) as rx:
        rx.fail_next(503, times=9)  # down for the first nine attempts
        cfg = AlertsConfig(webhook_url=rx.url, retry_initial_s=0.2, retry_max_s=60.0)
        svc = AlertService(cfg, tmp_path, secret=SecretStr(secret), geocoder=NoGeocoder(),
                           monotonic=clock, sleep=clock.sleep, rand=lambda: 0.0)  # fmt: skip
        async with svc:
            sender = asyncio.create_task(svc.run(), name="alert sender")
            try:
                old = await _raise(svc)  # fails at 0, 0.1, 0.3, 0.7, 1.5, 3.1; then due at 6.3
                for n in range(2, 7):
                    await rx.wait_for(0, attempts=n - 1)
                    await clock.jump()
                await rx.wait_for(0, attempts=6)
                new = await _raise(svc)  # fails at 3.1, 3.2, 3.4; then due at 3.8
                for n in range(8, 10):
                    await rx.wait_for(0, attempts=n - 1)
                    await clock.jump()
                await rx.wait_for(0, attempts=9)
                await clock.jump()  # to 3.8: the new alert is delivered; the old one follows
                await rx.wait_for(2)  # without the clock moving on to its own due time, 6.3
                after = clock.now - 1000.0
            finally:
                sender.cancel()
                await asyncio.gather(sender, return_exceptions=True)
    times = {d.id: d.received_at for d in rx.deliveries}
    record_property("second_delivery_after_first_s", times[old] - times[new])
    assert [a.id for a in rx.attempts] == [old] * 6 + [new] * 3 + [new, old]
    assert after == pytest.approx(3.8)


# -- issue 17: what a receiver (or whatever answers at its address) can do to the sender --------


def _svc(url: str, tmp_path: Path, secret: str, **kw: Any) -> AlertService:
    cfg = AlertsConfig(webhook_url=url, retry_initial_s=0.05, retry_max_s=0.2, timeout_s=5.0)
    return AlertService(cfg, tmp_path, secret=SecretStr(secret), geocoder=NoGeocoder(), **kw)


@contextlib.asynccontextmanager
async def _app(routes: list[web.RouteDef]) -> AsyncIterator[tuple[str, list[str]]]:
    """A real aiohttp server on 127.0.0.1 with ``routes``; yields its base URL and the paths hit."""
    hits: list[str] = []

    @web.middleware
    async def record(request: web.Request, handler: Any) -> web.StreamResponse:
        hits.append(request.path_qs)
        response: web.StreamResponse = await handler(request)
        return response

    app = web.Application(middlewares=[record])
    app.add_routes(routes)
    runner = web.AppRunner(app)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", 0)
    await site.start()
    try:
        yield f"http://127.0.0.1:{runner.addresses[0][1]}", hits
    finally:
        await runner.cleanup()


def _secret() -> str:
    return "whsec_" + base64.b64encode(secrets.token_bytes(24)).decode()


async def test_a_1_gb_answer_is_read_4_kib_deep(
    tmp_path: Path, record_property: Callable[[str, object], None]
) -> None:
    """Item 3: a 200 with a 1 GB body took RSS 425 MB → 2.1 GB (the body was read whole)."""
    sent = [0]

    async def huge(request: web.Request) -> web.StreamResponse:
        await request.read()
        response = web.StreamResponse(status=200, headers={"Content-Length": str(2**30)})
        await response.prepare(request)
        chunk = b"x" * 65536
        with contextlib.suppress(ConnectionError):
            while sent[0] < 2**30:
                await response.write(chunk)
                sent[0] += len(chunk)
        return response

    async with _app([web.post("/hook", huge)]) as (base, _):
        svc = _svc(f"{base}/hook", tmp_path, _secret())
        async with svc:
            sender = asyncio.create_task(svc.run(), name="alert sender")
            try:
                t0 = time.monotonic()
                await _raise(svc)
                await wait_for(lambda: svc.state().delivered, 20, "delivered")
                took = time.monotonic() - t0
            finally:
                sender.cancel()
                await asyncio.gather(sender, return_exceptions=True)
    record_property("bytes_served_before_the_close", sent[0])
    record_property("seconds", round(took, 3))
    assert took < 5.0 and sent[0] < 64 * 2**20, (took, sent[0])  # socket buffers, not 1 GiB


async def test_a_receiver_with_a_skewed_clock_delays_the_alert_but_never_loses_it(
    tmp_path: Path,
) -> None:
    """Item 5: a clock 400 s off got a 401 from the project's own receiver, and the session's
    one alert was marked failed after one attempt. Now it stays queued, health says why, and
    it goes out once the clock is right (NTP reached a server)."""
    secret, skew = _secret(), [400.0]
    async with Receiver(secret) as rx:
        svc = _svc(rx.url, tmp_path, secret, wall_clock=lambda: time.time() + skew[0])
        async with svc:
            sender = asyncio.create_task(svc.run(), name="alert sender")
            try:
                alert_id = await _raise(svc)
                await wait_for(lambda: len(rx.attempts) >= 3, 10, "three attempts")
                during = svc.state()
                skew[0] = 0.0
                await wait_for(lambda: svc.state().delivered, 10, "delivered")
                after = svc.state()
            finally:
                sender.cancel()
                await asyncio.gather(sender, return_exceptions=True)
    assert {a.status for a in rx.attempts[:3]} == {401}
    assert during.queued == 1 and during.rejecting is not None and "HTTP 401" in during.rejecting
    assert rx.delivered_ids() == [alert_id]
    assert after.rejecting is None and after.delivered == 1 and after.queued == 0


async def test_redirects_are_followed_only_307_308_to_the_same_origin(tmp_path: Path) -> None:
    """Item 5: a 307 gave `failed`. Same-origin 307/308 are followed; a 302, or a 307 to
    another origin, is a rejection (kept queued) and the other origin never sees the alert."""
    async with _app([web.post("/{tail:.*}", _accept)]) as (elsewhere, elsewhere_hits):

        async def moved(request: web.Request) -> web.Response:
            await request.read()
            to = {"/same": "/hook?k=1", "/found": "/hook", "/away": f"{elsewhere}/steal"}
            code = 302 if request.path == "/found" else 307
            return web.Response(status=code, headers={"Location": to[request.path]})

        routes = [web.post(p, moved) for p in ("/same", "/found", "/away")]
        async with _app([*routes, web.post("/hook", _accept)]) as (base, hits):
            outcomes = {}
            for path in ("/same", "/found", "/away"):
                svc = _svc(f"{base}{path}", tmp_path / path.strip("/"), _secret())
                async with svc:
                    sender = asyncio.create_task(svc.run(), name="alert sender")
                    try:
                        await _raise(svc)
                        outcomes[path] = await _verdict(svc)
                    finally:
                        sender.cancel()
                        await asyncio.gather(sender, return_exceptions=True)
    assert outcomes["/same"].delivered == 1 and hits[:2] == ["/same", "/hook?k=1"]
    for path in ("/found", "/away"):
        state = outcomes[path]
        assert state.delivered == 0 and state.queued == 1, path
        assert state.rejecting is not None and "not followed" in state.rejecting, path
    assert "steal" not in (outcomes["/away"].rejecting or "")  # the other origin's path, redacted
    assert elsewhere_hits == []


async def _verdict(svc: AlertService) -> AlertsState:
    """The state once the alert was delivered or rejected."""
    await wait_for(lambda: svc.state().delivered or svc.state().rejecting, 10, "a verdict")
    return svc.state()


async def _accept(request: web.Request) -> web.Response:
    await request.read()
    return web.Response(status=204)


async def test_no_reason_carries_the_webhook_urls_path_or_query(tmp_path: Path) -> None:
    """Item 9: a garbage status line put the full URL (path and query: credentials) into the
    `alert_retry` log and the outbox's `last_error`."""

    served: list[int] = []

    async def garbage(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        served.append(1)
        with contextlib.suppress(ConnectionError):
            await reader.read(65536)
            writer.write(b"HTTP/1.1 twohundred OK\r\n\r\n")
            await writer.drain()
        writer.close()
        with contextlib.suppress(ConnectionError):
            await writer.wait_closed()

    server = await asyncio.start_server(garbage, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    url = f"http://127.0.0.1:{port}/services/T0SECRET/B0SECRET?token=s3cr3t"
    try:
        with capture_logs(processors=[merge_contextvars]) as logs:
            svc = _svc(url, tmp_path, _secret())
            async with svc:
                sender = asyncio.create_task(svc.run(), name="alert sender")
                try:
                    alert_id = await _raise(svc)
                    await wait_for(lambda: len(served) >= 4, 10, "four attempts")
                    await wait_for(lambda: svc.state().last_error, 10, "an error")
                    last = svc.state().last_error
                finally:
                    sender.cancel()
                    await asyncio.gather(sender, return_exceptions=True)
    finally:
        server.close()
        await server.wait_closed()
    row = await read_outbox(tmp_path, lambda store: store.get_alert(alert_id))
    assert row is not None and row.last_error
    texts = [repr(logs), last or "", row.last_error]
    for secret_part in ("T0SECRET", "B0SECRET", "s3cr3t"):
        assert not [t for t in texts if secret_part in t], secret_part
    assert "127.0.0.1" in row.last_error  # the reason is still useful: it names the host


async def test_an_outbox_of_another_schema_is_moved_aside_not_crash_looped(
    tmp_path: Path,
) -> None:
    """Item 10: an `alerts` table without `delivered_at` made every start fail ("task 'alert
    sender' failed: OperationalError", exit 1). Now the file is moved aside, said so, and a
    fresh outbox takes the flight's alert."""
    path = outbox_path(tmp_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    old = sqlite3.connect(path)
    old.executescript(
        "CREATE TABLE alerts (id TEXT PRIMARY KEY, body BLOB, state TEXT);"
        "INSERT INTO alerts VALUES ('alert_old', x'00', 'queued');"
    )
    old.commit()
    old.close()
    secret = _secret()
    async with Receiver(secret) as rx:
        with capture_logs(processors=[merge_contextvars]) as logs:
            svc = _svc(rx.url, tmp_path, secret)
            async with svc:
                sender = asyncio.create_task(svc.run(), name="alert sender")
                try:
                    alert_id = await _raise(svc)
                    await rx.wait_for(1, within_s=10)
                    state = svc.state()
                finally:
                    sender.cancel()
                    await asyncio.gather(sender, return_exceptions=True)
    (aside,) = await asyncio.to_thread(lambda: list(tmp_path.glob("outbox.sqlite3.incompat*[0-9]")))
    kept = sqlite3.connect(aside)
    try:
        assert kept.execute("SELECT id FROM alerts").fetchall() == [("alert_old",)]
    finally:
        kept.close()
    assert rx.delivered_ids() == [alert_id]
    assert state.degraded is not None and "moved to outbox.sqlite3.incompatible-" in state.degraded
    assert "delivered_at" in state.degraded
    assert [e for e in logs if e["event"] == "outbox_moved_aside"]
