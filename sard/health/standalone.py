"""`sard health --standalone`: the checks a daemon would need, run here without a daemon.

Each check returns a `Check`; none raises. They answer: does the config validate, does the
model load and run a frame, does the camera give a frame, does the autopilot send heartbeats
(within 3 s of the link being up), is the webhook endpoint reachable (TCP, nothing is posted),
and is the outbox directory writable with enough free space.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import tempfile
from collections.abc import Awaitable, Callable
from urllib.parse import urlsplit

import numpy as np

from sard.alerts.state import resolve_state_dir
from sard.camera import open_source, opened
from sard.config import SardConfig
from sard.detect.detector import Detector
from sard.errors import SardError
from sard.health.report import Check, HealthReport
from sard.telemetry.hub import TelemetryHub

HEARTBEAT_WITHIN_S = 3.0


async def check_model(cfg: SardConfig) -> Check:
    def load_and_run() -> str:
        det = Detector.from_config(cfg.detect)
        frame = np.zeros((cfg.camera.height, cfg.camera.width, 3), np.uint8)
        result = det.detect(frame, tiling="off")
        return f"{det.path.name} ran a frame in {result.ms:.0f} ms"

    try:
        return Check.ok("model", await asyncio.to_thread(load_and_run))
    except SardError as err:
        return Check.failed("model", str(err))


async def check_camera(cfg: SardConfig, within_s: float = 10.0) -> Check:
    device = cfg.camera.source
    if device.startswith("/dev/") and not await asyncio.to_thread(os.path.exists, device):
        # at once: the reader would retry for `within_s` to report what a stat says now
        return Check.failed("camera", f"{device}: no such device (not plugged in?)")
    try:
        async with opened(lambda: open_source(cfg.camera)) as camera:
            frame = await camera.latest(timeout=within_s)
            if frame is None:
                return Check.failed("camera", camera.state().reason or f"no frame in {within_s} s")
            return Check.ok("camera", f"{frame.width}x{frame.height} frame")
    except SardError as err:
        return Check.failed("camera", str(err))


async def check_autopilot(cfg: SardConfig) -> Check:
    try:
        async with TelemetryHub(cfg.telemetry) as hub:
            await hub.wait_connected(cfg.telemetry.connect_timeout_s)
            await asyncio.sleep(HEARTBEAT_WITHIN_S)
            if not hub.connected:
                return Check.failed("autopilot", f"no heartbeat within {HEARTBEAT_WITHIN_S:g} s")
            return Check.ok("autopilot", f"heartbeat on {cfg.telemetry.connect}")
    except SardError as err:
        return Check.failed("autopilot", str(err))


async def check_webhook(cfg: SardConfig, within_s: float = 5.0) -> Check:
    if cfg.alerts.webhook_url is None:
        return Check.ok("webhook", "no webhook configured (STATUSTEXT and files only)")
    url = urlsplit(str(cfg.alerts.webhook_url))
    host = url.hostname or ""
    port = url.port or (443 if url.scheme == "https" else 80)
    try:
        _, writer = await asyncio.wait_for(asyncio.open_connection(host, port), within_s)
    except (OSError, TimeoutError) as err:
        return Check.failed("webhook", f"{host}:{port} unreachable: {err or 'timeout'}")
    writer.close()
    await writer.wait_closed()
    return Check.ok("webhook", f"{host}:{port} reachable")


def check_outbox(cfg: SardConfig) -> Check:
    state = resolve_state_dir(cfg.service.state_dir)
    try:
        state.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=state, prefix=".health-"):
            pass
        free_mb = shutil.disk_usage(state).free / 1e6
    except OSError as err:
        return Check.failed("outbox", f"{state} not writable: {err.strerror or err}")
    if free_mb < cfg.health.min_free_mb:
        return Check.failed(
            "outbox", f"{state}: {free_mb:.0f} MB free < {cfg.health.min_free_mb:g} MB"
        )
    return Check.ok("outbox", f"{state}: {free_mb:.0f} MB free")


Progress = Callable[[str, Check | None], None]
"""Told ``(name, None)`` as a check starts and ``(name, check)`` when it is done."""


async def standalone_report(
    cfg: SardConfig,
    *,
    skip: frozenset[str] = frozenset(),
    config: Check | None = None,
    progress: Progress | None = None,
) -> HealthReport:
    """Run every check not named in ``skip``; ``config`` is the caller's verdict on the config
    (`sard health` runs `sard run`'s preflight), ok by default. ``progress`` hears of each check
    as it starts and ends: the camera may take 10 s and the autopilot 13 s to fail."""
    say = progress or (lambda _name, _check: None)
    checks = [config or Check.ok("config")]
    say("config", checks[0])
    runs: dict[str, Callable[[], Awaitable[Check]]] = {
        "model": lambda: check_model(cfg),
        "camera": lambda: check_camera(cfg),
        "autopilot": lambda: check_autopilot(cfg),
        "webhook": lambda: check_webhook(cfg),
        "outbox": lambda: asyncio.to_thread(check_outbox, cfg),  # statvfs, a test write
    }
    for name, run in runs.items():
        if name in skip:
            continue
        say(name, None)
        checks.append(await run())
        say(name, checks[-1])
    return HealthReport(tuple(checks))
