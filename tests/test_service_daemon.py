"""The daemon as a whole: real MAVLink from the fake autopilot, a real camera source (an image
folder), the real ONNX model, a fake NOTIFY_SOCKET and the health endpoint over HTTP."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Iterator
from pathlib import Path

import aiohttp
import cv2
import numpy as np
import pytest

from sard.config import SardConfig, parse_config
from sard.errors import RuntimeFailure
from sard.health import Check, Notifier
from sard.service.daemon import Service, telemetry_hub
from sard.service.pipeline import FrameOutcome
from sitl.autopilot import FakeAutopilot, free_udp_port
from sitl.scenario import Flight, Scenario

pytestmark = pytest.mark.e2e

LATENCY_S = 0.25
HOVER = Scenario(name="hover", arm_at_s=0.0, flight=Flight(pattern="hover", altitude_m=20.0))


@pytest.fixture
def frames_dir(tmp_path: Path) -> Path:
    folder = tmp_path / "frames"
    folder.mkdir()
    rng = np.random.default_rng(1)
    for i in range(4):
        img = rng.integers(60, 140, size=(240, 320, 3), dtype=np.uint8)
        cv2.imwrite(str(folder / f"{i:03d}.png"), img)
    return folder


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify"))
    yield sock
    sock.close()


def daemon_config(port: int, frames: Path, model: str, state: Path) -> SardConfig:
    return parse_config(
        {
            "service": {"state_dir": str(state)},
            "camera": {
                "source": str(frames),
                "fps": 10.0,
                "loop": True,
                "width": 320,
                "height": 240,
                "latency_s": LATENCY_S,
            },
            "detect": {"model": model, "tiling": "off", "input_size": 320},
            "telemetry": {"connect": f"udpin://127.0.0.1:{port}"},
            "health": {"port": 0},
        }
    )


async def next_message(sock: socket.socket, within_s: float) -> str:
    loop = asyncio.get_running_loop()
    sock.setblocking(False)
    data = await asyncio.wait_for(loop.sock_recv(sock, 4096), within_s)
    return data.decode()


async def test_ready_health_watchdog_and_graceful_stop(
    model: str, frames_dir: Path, notify_socket: socket.socket, tmp_path: Path
) -> None:
    port = free_udp_port()
    cfg = daemon_config(port, frames_dir, model, tmp_path / "state")
    notifier = Notifier(notify_socket.getsockname(), watchdog_usec=1_000_000)
    service = Service(cfg, notifier=notifier)
    service.outcomes = outcomes = asyncio.Queue[FrameOutcome](64)
    with FakeAutopilot(f"udpout://127.0.0.1:{port}", scenario=HOVER):
        task = asyncio.create_task(service.run(), name="service under test")
        try:
            ready = await next_message(notify_socket, within_s=30)
            assert ready.startswith("READY=1\nSTATUS=")
            # where `sard health` finds the port it bound (issue 16), until the clean stop
            advertised = tmp_path / "state" / "health.addr"
            assert advertised.read_text() == f"127.0.0.1:{service.health_port}\n"
            async with (
                aiohttp.ClientSession() as http,
                http.get(f"http://127.0.0.1:{service.health_port}/healthz") as resp,
            ):
                body = await resp.json()
            levels = {c["name"]: c["level"] for c in body["checks"]}
            assert levels["model"] == "ok"
            assert levels["camera"] == "ok"
            assert resp.status == 200
            messages = [await next_message(notify_socket, within_s=5) for _ in range(2)]
            assert "WATCHDOG=1" in messages
            assert service.metrics.value("sard_frames_processed_total") > 0
            async with (
                aiohttp.ClientSession() as http,
                http.get(f"http://127.0.0.1:{service.health_port}/metrics") as resp,
            ):
                text = await resp.text()
            # the detector's frames, recorded by the daemon into its own registry, once each
            assert service.metrics.value("sard_detect_seconds_count") > 0
            assert 'sard_detect_frames_total{decision="off"}' in text
            assert "sard_inference_seconds" not in text and "sard_tiles_per_frame" not in text
            # the pose is the one at the frame's exposure: its arrival − camera.latency_s
            posed = None
            while posed is None or posed.pose is None:
                posed = await asyncio.wait_for(outcomes.get(), 5.0)
            assert posed.pose.t == pytest.approx(posed.t - LATENCY_S)
        finally:
            service.stop()
            await asyncio.wait_for(task, timeout=10)
        assert not advertised.exists()
        stop_messages: list[str] = []
        while not any(m.startswith("STOPPING=1") for m in stop_messages):
            stop_messages.append(await next_message(notify_socket, within_s=2))
    notifier.close()
    await asyncio.get_running_loop().shutdown_default_executor()


class _BrokenSender:
    """An alert sink whose sender task has a programming error."""

    async def run(self) -> None:
        await asyncio.sleep(0.2)
        raise TypeError("boom")

    async def raise_alert(self, person: object) -> str | None:
        return None

    def checks(self) -> list[Check]:
        return []


async def test_a_programming_error_stops_the_service_naming_the_task(
    model: str, frames_dir: Path, tmp_path: Path
) -> None:
    port = free_udp_port()
    cfg = daemon_config(port, frames_dir, model, tmp_path / "state")
    service = Service(cfg, alerts_factory=lambda _hub, _metrics: _BrokenSender())
    with (
        FakeAutopilot(f"udpout://127.0.0.1:{port}", scenario=HOVER),
        pytest.raises(RuntimeFailure, match=r"task 'alert sender' failed: TypeError: boom"),
    ):
        await asyncio.wait_for(service.run(), timeout=30)


def test_the_hub_asks_for_what_the_config_needs(tmp_path: Path) -> None:
    """The daemon's hub asks for the gimbal with a gimbal mount only, for TERRAIN_REPORT with a
    DEM, and for RC_CHANNELS only with an RC marking switch that can act (marking on)."""

    def asked(**sections: object) -> set[str]:
        return {w.message for w in telemetry_hub(parse_config(sections)).wanted}

    base = asked()
    assert "GIMBAL_DEVICE_ATTITUDE_STATUS" in base and not {"TERRAIN_REPORT", "RC_CHANNELS"} & base
    assert "GIMBAL_DEVICE_ATTITUDE_STATUS" not in asked(camera={"mount": "fixed"})
    assert asked(geo={"dem": [str(tmp_path / "dem.tif")]}) == base | {"TERRAIN_REPORT"}
    switch = {"mark_rc_channel": 7}
    assert asked(mavlink=switch) == base  # marking off: the switch would gate nothing
    assert asked(mavlink={"mark": "roi", **switch}) == base | {"RC_CHANNELS"}
