"""The daemon with a MAVLink camera (issue 18): real MAVLink from the fake autopilot's camera
component, a real camera source (an image folder), the real ONNX model. A zoom mid-flight
changes the focal-length factor the daemon's frames are geolocated with; a camera that
disagrees with `[camera]` degrades health and warns; ``camera.source = "mavlink"`` opens the
URI the camera announces."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest
from structlog.testing import capture_logs
from test_service_daemon import daemon_config, frames_dir  # noqa: F401  (the fixture)

from sard.config import parse_config
from sard.service.daemon import Service
from sard.service.pipeline import FrameOutcome
from sard.telemetry.camera_proto import zoom_factor
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.autopilot.camera import CameraSpec
from sitl.scenario import Flight, Scenario

pytestmark = pytest.mark.e2e

HOVER = Scenario(name="hover", arm_at_s=0.0, flight=Flight(pattern="hover", altitude_m=20.0))


async def _next_zoom(outcomes: asyncio.Queue[FrameOutcome], zoom: float) -> FrameOutcome:
    while True:
        outcome = await outcomes.get()
        if math.isclose(outcome.zoom, zoom, rel_tol=1e-4):
            return outcome


async def test_the_daemon_geolocates_each_frame_at_the_announced_zoom(
    model: str,
    frames_dir: Path,  # noqa: F811
    tmp_path: Path,
) -> None:
    port = free_udp_port()
    cfg = daemon_config(port, frames_dir, model, tmp_path / "state")  # 320×240, 76°
    service = Service(cfg)
    service.outcomes = outcomes = asyncio.Queue[FrameOutcome](8)
    spec = CameraSpec(wide_hfov_deg=70.0)  # 6° from the configured 76°: a mismatch
    url = f"udpout://127.0.0.1:{port}"
    with capture_logs() as logs, FakeAutopilot(url, scenario=HOVER, camera=spec) as fake:
        task = asyncio.create_task(service.run(), name="service under test")
        try:
            await asyncio.wait_for(_next_zoom(outcomes, 1.0), 30.0)
            fake.set_zoom(4.0)
            narrow = fake.camera_hfov_deg
            assert narrow is not None
            zoomed = await asyncio.wait_for(_next_zoom(outcomes, zoom_factor(70.0, narrow)), 15.0)
            assert zoomed.zoom == pytest.approx(4.0, rel=1e-4)
            await wait_for(lambda: service.health().problems(), 5.0, "a health problem")
            problems = list(service.health().problems())
            await wait_for(lambda: any(e["event"] == "camera_geometry_mismatch" for e in logs),
                           5.0, "the start-up warning")  # fmt: skip
        finally:
            service.stop()
            await asyncio.wait_for(task, timeout=10)
    assert any(
        p.startswith("geometry: configured camera disagrees with MAVLink camera 1/100: hfov 76.0°")
        for p in problems
    ), problems
    warned = [e for e in logs if e["event"] == "camera_geometry_mismatch"]
    assert len(warned) == 1 and "resolution 320×240 configured, 1920×1080" in warned[0]["reason"]
    await asyncio.get_running_loop().shutdown_default_executor()


async def test_camera_source_mavlink_opens_the_announced_stream(model: str, tmp_path: Path) -> None:
    """No RTSP server runs: the reader's reason moves from "no stream announced yet" to the
    announced URI failing to open, which is how far this test follows it."""
    port, rtsp = free_udp_port(), free_udp_port()
    uri = f"rtsp://127.0.0.1:{rtsp}/zoomcam"
    cfg = parse_config(
        {
            "service": {"state_dir": str(tmp_path / "state")},
            "camera": {"source": "mavlink", "retry_interval_s": 0.2, "open_timeout_s": 1.0},
            "detect": {"model": model, "tiling": "off", "input_size": 320},
            "telemetry": {"connect": f"udpin://127.0.0.1:{port}"},
            "health": {"port": 0},
        }
    )
    service = Service(cfg)
    task = asyncio.create_task(service.run(), name="service under test")
    try:

        def camera_reason() -> str:
            camera = service._camera  # the reader the daemon opened
            return "" if camera is None else camera.state().reason

        await wait_for(lambda: "no stream announced yet" in camera_reason(), 30.0, "unannounced")
        url = f"udpout://127.0.0.1:{port}"
        with FakeAutopilot(url, scenario=HOVER, camera=CameraSpec(uri=uri)):
            await wait_for(lambda: f"127.0.0.1:{rtsp}" in camera_reason(), 20.0, "the URI tried")
    finally:
        service.stop()
        await asyncio.wait_for(task, timeout=10)
    await asyncio.get_running_loop().shutdown_default_executor()
