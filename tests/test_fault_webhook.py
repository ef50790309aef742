"""Webhook down, then up: the alerts that backed off meanwhile go out at once.

Found by `benchmarks/webhook_down.py`: after a 3-min outage, 10 alerts took 171 s after the
receiver came back, because each waited out its own exponential backoff (up to
``retry_max_s`` = 300 s) although the first delivery had just proved the endpoint up.
The longer runs, Retry-After and 410 are in tests/test_alerts_delivery.py and the benchmark.
"""

from __future__ import annotations

import asyncio
import base64
import secrets
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from pydantic import SecretStr

from sard.alerts import payload as pl
from sard.alerts.annotate import Box
from sard.alerts.geocode import NoGeocoder
from sard.alerts.receiver import Receiver
from sard.alerts.service import AlertService, Sighting
from sard.alerts.session import new_id
from sard.config.alerts import AlertsConfig

pytestmark = pytest.mark.fault


async def _raise(svc: AlertService) -> str:
    alert_id = await svc.raise_alert(new_id("ses", time.time()), Sighting(
        track_id=1, fix=pl.Fix(50.2944, 18.6735, 3.0), confidence=0.8, detected_at=time.time(),
        drone=pl.DronePose(50.2943, 18.6733, 275.0), detections=[Box(10, 10, 50, 90, 0.8, 1)],
        frame=np.zeros((48, 64, 3), np.uint8), model="yolox_nano",
    ))  # fmt: skip
    assert alert_id is not None
    return alert_id


async def test_backed_off_alerts_follow_the_first_delivery(
    tmp_path: Path, record_property: Callable[[str, object], None]
) -> None:
    secret = "whsec_" + base64.b64encode(secrets.token_bytes(24)).decode()
    probe = Receiver(secret)
    await probe.start()
    port, url = probe._port, probe.url
    await probe.stop()  # the port now refuses connections
    cfg = AlertsConfig(webhook_url=url, retry_initial_s=0.2, retry_max_s=60.0)
    svc = AlertService(cfg, tmp_path, secret=SecretStr(secret), geocoder=NoGeocoder(),
                       rand=lambda: 0.0)  # fmt: skip
    async with svc:
        sender = asyncio.create_task(svc.run(), name="alert sender")
        try:
            old = await _raise(svc)  # fails at 0, 0.1, 0.3, 0.7, 1.5, 3.1; then due at 6.3 s
            await asyncio.sleep(3.2)
            new = await _raise(svc)  # fails at 3.2, 3.3, 3.5, 3.9; then due at 4.7 s
            await asyncio.sleep(0.8)
            async with Receiver(secret, port=port) as rx:
                await rx.wait_for(2, within_s=15)
                times = {d.id: d.received_at for d in rx.deliveries}
        finally:
            sender.cancel()
            await asyncio.gather(sender, return_exceptions=True)
    gap = times[old] - times[new]
    record_property("second_delivery_after_first_s", gap)
    # without following the first delivery, the old alert would wait for its 6.3 s slot (≥ 1.6 s)
    assert set(times) == {old, new} and gap < 0.8, times
