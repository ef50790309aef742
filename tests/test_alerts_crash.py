"""kill -9 between "queued" and "delivered": the next sender delivers it, under the same id."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import os
import secrets
import signal
import sys
from pathlib import Path

import pytest
from pydantic import SecretStr

from sard.alerts.geocode import Place
from sard.alerts.service import AlertService
from sard.config.alerts import AlertsConfig
from sitl.receiver import Receiver

# The child is a real sard sender: it queues one alert, starts delivering it to a receiver that
# holds the request open, and is SIGKILLed mid-delivery. The secret comes from the environment,
# as in production.
CHILD = r"""
import asyncio, sys, time
from pathlib import Path
import numpy as np
from sard.alerts import payload as pl
from sard.alerts.annotate import Box
from sard.alerts.service import AlertService, Sighting
from sard.alerts.session import new_id
from sard.config.alerts import AlertsConfig
from sard.logs import configure_logging

class NoPlace:
    def nearest(self, lat, lon):
        return None

async def main():
    configure_logging(stream=sys.stderr)  # stdout is the line protocol to the test
    cfg = AlertsConfig(webhook_url=sys.argv[2], retry_initial_s=0.05, retry_max_s=0.1)
    async with AlertService(cfg, Path(sys.argv[1]), geocoder=NoPlace()) as svc:
        alert_id = await svc.raise_alert(new_id("ses", time.time()), Sighting(
            track_id=1, fix=pl.Fix(46.5, 6.6, 3.0),
            confidence=0.8, detected_at=time.time(), drone=pl.DronePose(46.5, 6.6, 400.0),
            detections=[Box(10, 10, 50, 90, 0.8, 1)], frame=np.zeros((120, 160, 3), np.uint8),
            model="yolox_nano sha256:5d9e2fc4a0b1",
        ))
        sys.stdout.write(f"QUEUED {alert_id}\n")
        sys.stdout.flush()
        await svc.run()

asyncio.run(main())
"""


class NoPlace:
    def nearest(self, lat: float, lon: float) -> Place | None:
        return None


@pytest.mark.fault
async def test_kill_9_mid_delivery_then_restart_delivers_same_id(tmp_path: Path) -> None:
    secret = "whsec_" + base64.b64encode(secrets.token_bytes(32)).decode()
    async with Receiver(secret) as rx:
        rx.hang_next()
        env = {**os.environ, "SARD_WEBHOOK_SECRET": secret}
        child = await asyncio.create_subprocess_exec(
            sys.executable,
            "-c",
            CHILD,
            str(tmp_path),
            rx.url,
            stdout=asyncio.subprocess.PIPE,
            env=env,
        )
        try:
            assert child.stdout is not None
            line = await asyncio.wait_for(child.stdout.readline(), 60)
            assert line.startswith(b"QUEUED alert_"), line
            alert_id = line.split()[1].decode()
            await rx.wait_for(0, attempts=1, within_s=30)  # the request is in flight
            assert rx.deliveries == []
        finally:
            with contextlib.suppress(ProcessLookupError):
                child.send_signal(signal.SIGKILL)
            await child.wait()
        assert child.returncode == -signal.SIGKILL
        rx.release()

        cfg = AlertsConfig(webhook_url=rx.url, retry_initial_s=0.05, retry_max_s=0.1)
        async with AlertService(cfg, tmp_path, secret=SecretStr(secret), geocoder=NoPlace()) as svc:
            assert svc.state().queued == 1
            sender = asyncio.create_task(svc.run(), name="alert sender")
            try:
                await rx.wait_for(1, within_s=15)
            finally:
                sender.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await sender
    assert rx.delivered_ids() == [alert_id]
    assert {a.id for a in rx.attempts} == {alert_id}  # the same webhook-id before and after
