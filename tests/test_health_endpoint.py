"""Health: the notify protocol on a fake NOTIFY_SOCKET, the watchdog-on-progress rule, HTTP."""

from __future__ import annotations

import asyncio
import contextlib
import socket
from collections.abc import Iterator
from pathlib import Path

import aiohttp
import pytest

from sard.health import Check, HealthReport, Metrics, Notifier, serve_health, watchdog_on_progress
from sard.health.server import ConnectionGate


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify"))
    sock.setblocking(False)
    yield sock
    sock.close()


def received(sock: socket.socket) -> list[str]:
    out = []
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except BlockingIOError:
            return out


def test_notify_messages_reach_the_socket(notify_socket: socket.socket) -> None:
    notifier = Notifier(notify_socket.getsockname(), watchdog_usec=2_000_000)
    try:
        assert notifier.watchdog_interval_s == 1.0
        assert notifier.ready("link up, 1 frame, model yolox")
        assert notifier.status("42 frames")
        assert notifier.stopping()
    finally:
        notifier.close()
    assert received(notify_socket) == [
        "READY=1\nSTATUS=link up, 1 frame, model yolox",
        "STATUS=42 frames",
        "STOPPING=1\nSTATUS=stopping",
    ]


def test_without_notify_socket_nothing_is_sent(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    notifier = Notifier()
    assert not notifier.enabled
    assert not notifier.ready("x")


async def test_watchdog_pings_only_while_frames_progress(notify_socket: socket.socket) -> None:
    notifier = Notifier(notify_socket.getsockname())
    frames = 0

    async def run_with_progress(seconds: float, advancing: bool) -> None:
        nonlocal frames
        end = asyncio.get_running_loop().time() + seconds
        while asyncio.get_running_loop().time() < end:
            if advancing:
                frames += 1
            await asyncio.sleep(0.005)

    task = asyncio.create_task(watchdog_on_progress(notifier, lambda: frames, interval_s=0.05))
    try:
        await run_with_progress(0.3, advancing=True)
        pings_while_working = received(notify_socket)
        await run_with_progress(0.3, advancing=False)
        pings_while_stalled = received(notify_socket)
    finally:
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        notifier.close()
    assert len(pings_while_working) >= 3
    assert set(pings_while_working) == {"WATCHDOG=1"}
    assert len(pings_while_stalled) <= 1  # at most the ping for the last progress


async def test_healthz_and_metrics_over_http() -> None:
    metrics = Metrics()
    metrics.frames.inc(3)
    metrics.frames_dropped.labels(stage="detector").inc()
    state = {"report": HealthReport((Check.ok("camera"), Check.degraded("outbox", "disk full")))}
    async with (
        serve_health(lambda: state["report"], metrics, "127.0.0.1", 0) as port,
        aiohttp.ClientSession() as http,
    ):
        async with http.get(f"http://127.0.0.1:{port}/healthz") as resp:
            assert resp.status == 200
            body = await resp.json()
        assert body["status"] == "degraded"
        assert body["checks"][1] == {"name": "outbox", "level": "degraded", "reason": "disk full"}
        state["report"] = HealthReport((Check.failed("link", "no heartbeat for 4.0 s"),))
        async with http.get(f"http://127.0.0.1:{port}/healthz") as resp:
            assert resp.status == 503
            assert HealthReport.from_json(await resp.json()).problems() == [
                "link: no heartbeat for 4.0 s"
            ]
        async with http.get(f"http://127.0.0.1:{port}/metrics") as resp:
            text = await resp.text()
        assert "sard_frames_total 3.0" in text
        assert 'sard_frames_dropped_total{stage="detector"} 1.0' in text
        assert "sard_detect_passes_total 0.0" in text  # the detector's, in the same registry
        assert "process_resident_memory_bytes" in text


async def test_health_refuses_non_loopback() -> None:
    with pytest.raises(ValueError, match="loopback"):
        async with serve_health(lambda: HealthReport(()), Metrics(), "0.0.0.0", 0):
            pass


def _established_to(port: int) -> int:
    """Server-side ESTABLISHED TCP sockets on 127.0.0.1:``port`` (from /proc/net/tcp)."""
    with open("/proc/net/tcp", encoding="ascii") as fh:
        rows = [r.split() for r in fh.readlines()[1:]]
    return sum(1 for r in rows if r[3] == "01" and int(r[1].split(":")[1], 16) == port)


@pytest.mark.fault
async def test_a_connection_flood_holds_the_endpoint_to_its_limit() -> None:
    """Issue 17 item 4: 1,100 idle connections under a 1,024-fd limit starved the camera.
    Now the endpoint holds at most its limit (the oldest goes first), a scrape still gets in,
    and silent connections are closed after the idle time."""
    gate = ConnectionGate(limit=16, idle_s=0.5)
    report = HealthReport((Check.ok("model"),))
    socks: list[socket.socket] = []
    async with serve_health(lambda: report, Metrics(), "127.0.0.1", 0, gate=gate) as port:
        try:
            for _ in range(200):
                s = socket.socket()
                s.setblocking(False)
                with contextlib.suppress(BlockingIOError):
                    s.connect(("127.0.0.1", port))
                socks.append(s)
                await asyncio.sleep(0)
            await asyncio.sleep(0.2)
            held = _established_to(port)
            async with (
                aiohttp.ClientSession() as http,
                http.get(f"http://127.0.0.1:{port}/healthz") as r,
            ):
                status = r.status
            await asyncio.sleep(0.8)  # past the idle time: the silent ones are closed
            after_idle = _established_to(port)
        finally:
            for s in socks:
                s.close()
    assert held <= 16 and status == 200, (held, status)
    assert gate.evicted >= 200 - 16 and after_idle == 0 and gate.timed_out > 0
