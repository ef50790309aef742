"""Soak: the demo scenario at real time for a long while; RSS, open files and threads sampled.

    nice -n 10 .venv/bin/python benchmarks/soak.py [--minutes 30] [--scale 0.5]

One live session (`sitl.live`: fake autopilot hovering over the demo scene, the scene camera,
the real service, the webhook receiver) runs for ``--minutes``. Every ``--every`` seconds the
process's RSS (VmRSS), open file descriptors (/proc/self/fd), threads (/proc/self/status, native
MAVSDK and onnxruntime threads included), frames processed and STATUSTEXTs received are sampled.
After a warm-up (the first 20 %, at least 60 s) RSS must stay within ±5 % of its post-warm-up
median and fds/threads must not grow. Prints one line per sample and a JSON summary; exits 1
when a criterion fails.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import structlog

from sitl.invariants import check_outgoing
from sitl.live import live_peers, scene_service


def proc_status() -> dict[str, int]:
    out = {}
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key in ("VmRSS", "Threads"):
                out[key] = int(value.split()[0])
    out["fds"] = len(os.listdir("/proc/self/fd"))
    return out


async def soak(minutes: float, every_s: float, scale: float, model: str | None) -> dict[str, Any]:
    samples: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory(prefix="sard-soak-") as tmp:
        async with live_peers(Path(tmp), model=model, scale=scale) as peers:
            service = scene_service(peers)
            task = asyncio.create_task(service.run(), name="sard service")
            t0 = time.monotonic()
            try:
                while (elapsed := time.monotonic() - t0) < minutes * 60:
                    if task.done():
                        task.result()
                        raise RuntimeError("the service ended by itself")
                    st = proc_status()
                    sample = {
                        "t_s": round(elapsed, 1),
                        "rss_mb": round(st["VmRSS"] / 1024, 1),
                        "fds": st["fds"],
                        "threads": st["Threads"],
                        "frames": service.metrics.value("sard_frames_processed_total"),
                        "statustexts": len(peers.fake.statustexts),
                        "alerts": len(peers.rx.deliveries),
                    }
                    samples.append(sample)
                    print(json.dumps(sample), flush=True)
                    await asyncio.sleep(every_s)
            finally:
                service.stop()
                await asyncio.wait_for(task, timeout=30)
            bad_mavlink = check_outgoing(peers.fake)
            lag = service.metrics.loop_lag_p99()[0] * 1000
            delivered = peers.rx.delivered_ids()
    warm = max(60.0, 0.2 * minutes * 60)
    after = [s for s in samples if s["t_s"] >= warm] or samples[-1:]
    rss = [s["rss_mb"] for s in after]
    median = statistics.median(rss)
    first, last = after[0], after[-1]
    summary: dict[str, Any] = {
        "minutes": minutes,
        "samples": len(samples),
        "warmup_s": warm,
        "rss_median_mb": median,
        "rss_min_mb": min(rss),
        "rss_max_mb": max(rss),
        "rss_band_pct": round(
            100 * max(abs(max(rss) - median), abs(min(rss) - median)) / median, 2
        ),
        "rss_first_last_mb": [first["rss_mb"], last["rss_mb"]],
        "fds_first_last": [first["fds"], last["fds"]],
        "fds_max": max(s["fds"] for s in after),
        "threads_first_last": [first["threads"], last["threads"]],
        "threads_max": max(s["threads"] for s in after),
        "frames_processed": samples[-1]["frames"],
        "fps_processed": round(samples[-1]["frames"] / max(1.0, samples[-1]["t_s"]), 2),
        "statustexts": samples[-1]["statustexts"],
        "alerts_delivered": len(delivered),
        "alert_ids_unique": len(set(delivered)),
        "loop_lag_p99_ms_le": lag,
        "bad_mavlink": bad_mavlink,
    }
    summary["passed"] = bool(
        summary["rss_band_pct"] <= 5.0
        and last["fds"] <= first["fds"]
        and last["threads"] <= first["threads"]
        and len(delivered) == len(set(delivered)) == 1
        and not bad_mavlink
    )
    return summary


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--every", type=float, default=10.0, help="seconds between samples")
    parser.add_argument("--scale", type=float, default=0.5, help="scene resolution scale")
    parser.add_argument("--model", default=None, help="model path (default: $SARD_MODEL, …)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))
    summary = asyncio.run(soak(args.minutes, args.every, args.scale, args.model))
    print(json.dumps({"soak": summary}), flush=True)
    return 0 if summary["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
