"""Webhook down for minutes, then up: every alert delivered, one id each; Retry-After; 410.

    nice -n 10 .venv/bin/python benchmarks/webhook_down.py [--minutes 10] [--alerts 10]

The real `AlertService` (SQLite outbox + signed sender, the *default* retry settings unless
``--retry-max`` is given) sends to the loopback receiver, which is down — the port refuses
connections — for ``--minutes``; ``--alerts`` alerts (each its own session) are raised during
the outage. Then the receiver comes back on the same port, and the time until every alert was
delivered, and duplicates, are measured. Then: a ``503`` with ``Retry-After: 7`` (the gap until
the retry is measured) and a ``410`` (the endpoint is disabled, later alerts stay in the
outbox). Prints the figures as JSON; exits 1 when one does not hold.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import logging
import secrets
import sqlite3
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import structlog
from pydantic import SecretStr

from sard.alerts import payload as pl
from sard.alerts.annotate import Box
from sard.alerts.geocode import NoGeocoder
from sard.alerts.service import AlertService, Sighting
from sard.alerts.session import new_id
from sard.config.alerts import AlertsConfig
from sitl.receiver import Receiver


async def _raise(svc: AlertService) -> str:
    alert_id = await svc.raise_alert(new_id("ses", time.time()), Sighting(
        track_id=1, fix=pl.Fix(50.2944, 18.6735, 3.0), confidence=0.8, detected_at=time.time(),
        drone=pl.DronePose(50.2943, 18.6733, 275.0), detections=[Box(10, 10, 50, 90, 0.8, 1)],
        frame=np.zeros((240, 320, 3), np.uint8), model="yolox_nano",
    ))  # fmt: skip
    assert alert_id is not None
    return alert_id


def _states(state_dir: Path) -> dict[str, str]:
    con = sqlite3.connect(f"file:{state_dir / 'outbox.sqlite3'}?mode=ro", uri=True)
    try:
        return dict(con.execute("SELECT id, state FROM alerts").fetchall())
    finally:
        con.close()


async def run(minutes: float, alerts: int, retry_max: float | None) -> dict[str, Any]:
    secret = "whsec_" + base64.b64encode(secrets.token_bytes(24)).decode()
    out: dict[str, Any] = {"outage_s": minutes * 60, "alerts_during_outage": alerts}
    probe = Receiver(secret)
    await probe.start()
    port, url = probe._port, probe.url
    await probe.stop()  # from now on the port refuses connections: the webhook is down
    extra = {"retry_max_s": retry_max} if retry_max else {}
    cfg = AlertsConfig(webhook_url=url, **extra)
    out["retry_initial_s"], out["retry_max_s"] = cfg.retry_initial_s, cfg.retry_max_s
    with tempfile.TemporaryDirectory(prefix="sard-webhook-") as tmp:
        state = Path(tmp)
        async with AlertService(cfg, state, secret=SecretStr(secret), geocoder=NoGeocoder()) as svc:
            sender = asyncio.create_task(svc.run(), name="alert sender")
            try:
                ids = []
                t_down = time.monotonic()
                for i in range(alerts):
                    await asyncio.sleep(
                        max(0.0, t_down + i * minutes * 60 / alerts - time.monotonic())
                    )
                    ids.append(await _raise(svc))
                await asyncio.sleep(max(0.0, t_down + minutes * 60 - time.monotonic()))
                async with Receiver(secret, port=port) as rx:
                    t_up = time.monotonic()
                    await rx.wait_for(alerts, within_s=max(600.0, 2 * cfg.retry_max_s))
                    out["all_delivered_after_up_s"] = round(time.monotonic() - t_up, 2)
                    await asyncio.sleep(2.0)
                    got = rx.delivered_ids()
                    out["delivered"] = len(got)
                    out["unique_ids"] = len(set(got))
                    out["ids_match"] = set(got) == set(ids)
                    out["signatures_ok"] = all(a.signature_ok for a in rx.attempts)
                    # Retry-After: 7
                    rx.fail_next(503, retry_after="7")
                    n = len(rx.attempts)
                    retry_id = await _raise(svc)
                    await rx.wait_for(len(got) + 1, within_s=60)
                    tries = [a for a in rx.attempts[n:] if a.id == retry_id]
                    out["retry_after_7_gap_s"] = round(
                        tries[1].received_at - tries[0].received_at, 2
                    )
                    # 410 Gone: disable the endpoint, keep the alerts
                    rx.fail_next(410)
                    gone_id = await _raise(svc)
                    for _ in range(300):  # state() is a snapshot: poll it, 30 s at most
                        if svc.state().endpoint_disabled:
                            break
                        await asyncio.sleep(0.1)
                    out["disabled_by_410"] = bool(svc.state().endpoint_disabled)
                    n = len(rx.attempts)
                    later_id = await _raise(svc)
                    await asyncio.sleep(5.0)
                    out["attempts_after_disable"] = len(rx.attempts) - n
            finally:
                sender.cancel()
                await asyncio.gather(sender, return_exceptions=True)
        states = await asyncio.to_thread(_states, state)
    out["kept_after_410"] = {i: states.get(i) for i in (gone_id, later_id)}
    out["passed"] = bool(
        out["ids_match"] and out["delivered"] == out["unique_ids"] == alerts
        and out["retry_after_7_gap_s"] >= 7.0 and out["disabled_by_410"]
        and out["attempts_after_disable"] == 0 and all(out["kept_after_410"].values())
    )  # fmt: skip
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--alerts", type=int, default=10)
    parser.add_argument("--retry-max", type=float, default=None, help="s (default: config's)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR, stream=sys.stderr)
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.ERROR))
    figures = asyncio.run(run(args.minutes, args.alerts, args.retry_max))
    print(json.dumps({"webhook_down": figures}), flush=True)
    return 0 if figures["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
