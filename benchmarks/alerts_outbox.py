"""Alert numbers on this machine (docs/alerts.md), all in one run, side by side.

    nice -n 10 .venv/bin/python benchmarks/alerts_outbox.py [--runs 20]

1. `raise_alert` latency (annotate + JPEG + body + one SQLite transaction + operator files) for
   a 1920×1080 frame, per image mode (base64 / multipart / none);
2. raise → delivered latency to the loopback receiver (signature verified there);
3. offline geocoder: first load, resident memory it adds, and one lookup.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import contextlib
import logging
import resource
import secrets
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import structlog
from pydantic import SecretStr

from sard.alerts import payload as pl
from sard.alerts.annotate import Box
from sard.alerts.geocode import NoGeocoder, OfflineGeocoder
from sard.alerts.service import AlertService, Sighting
from sard.alerts.session import new_id
from sard.config.alerts import AlertsConfig
from sitl.receiver import Receiver


def frame() -> np.ndarray:
    """A 1080p aerial-like texture: blurred noise (pure noise would be a worst-case JPEG)."""
    rng = np.random.default_rng(1)
    img = rng.integers(40, 200, (1080, 1920, 3), dtype=np.uint8)
    return np.asarray(cv2.GaussianBlur(img, (0, 0), 3.0), dtype=np.uint8)


async def one_mode(mode: pl.ImageMode, runs: int, secret: str) -> tuple[float, float, int]:
    img = frame()
    raise_ms: list[float] = []
    deliver_ms: list[float] = []
    size = 0
    async with Receiver(secret) as rx:
        cfg = AlertsConfig(webhook_url=rx.url, image=mode, policy="per_target")
        with tempfile.TemporaryDirectory() as tmp:
            svc = AlertService(cfg, Path(tmp), secret=SecretStr(secret), geocoder=NoGeocoder())
            async with svc:
                sender = asyncio.create_task(svc.run())
                session = new_id("ses", time.time())
                for i in range(runs):
                    t0 = time.perf_counter()
                    await svc.raise_alert(session, Sighting(
                        track_id=i, fix=pl.Fix(46.5, 6.6, 2.0), confidence=0.9,
                        detected_at=time.time(), drone=pl.DronePose(46.5, 6.6, 400.0, 30.0, 0.0),
                        detections=[Box(900, 500, 960, 640, 0.9, i)], frame=img,
                        model="bench", gsd_m=0.01,
                    ))  # fmt: skip
                    t1 = time.perf_counter()
                    await rx.wait_for(i + 1)
                    t2 = time.perf_counter()
                    raise_ms.append((t1 - t0) * 1000)
                    deliver_ms.append((t2 - t0) * 1000)
                sender.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await sender
            size = max(len(d.image or b"") for d in rx.deliveries)
    return statistics.median(raise_ms), statistics.median(deliver_ms), size


def geocoder_numbers() -> tuple[float, float, float]:
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    geo = OfflineGeocoder()
    geo.load()
    load_s = time.perf_counter() - t0
    rss_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024
    t0 = time.perf_counter()
    for i in range(1000):
        geo.nearest(46.0 + i * 1e-3, 6.6)
    return load_s, rss_mb, (time.perf_counter() - t0) / 1000 * 1e6


async def main(runs: int) -> None:
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.ERROR))
    secret = "whsec_" + base64.b64encode(secrets.token_bytes(32)).decode()
    print(f"1920x1080 frame, {runs} alerts per mode, medians")
    print(f"{'mode':<10} {'raise_alert ms':>15} {'raise->delivered ms':>20} {'jpeg bytes':>11}")
    for mode in ("base64", "multipart", "none"):
        r, d, size = await one_mode(mode, runs, secret)
        print(f"{mode:<10} {r:15.1f} {d:20.1f} {size:11d}")
    load_s, rss_mb, lookup_us = geocoder_numbers()
    print(f"geocoder: load {load_s:.2f} s, +{rss_mb:.0f} MB RSS, lookup {lookup_us:.0f} us")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=20)
    asyncio.run(main(parser.parse_args().runs))
