"""Event-loop lag while the detector keeps every core busy, against the same loop idle.

    nice -n 10 .venv/bin/python benchmarks/loop_lag.py [--seconds 20] [--rounds 3]

One process, as in the daemon: a `DetectorExecutor` runs the real model back to back on a real
1920x1080 frame (YOLOX-nano 640, ``--threads`` intra-op threads, default one per core), while
the loop runs `sard.health.lag.measure_loop_lag` (a 100 ms timer; lateness recorded) and a
UDP echo on 127.0.0.1 every 20 ms (the round trip is what a MAVLink reply would wait). Rounds
alternate loaded / idle (no inference) so the machine's background load hits both alike.
Prints one JSON line per round and a summary.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sard.detect.detector import Detector, Settings
from sard.detect.executor import DetectorExecutor
from sard.health.lag import measure_loop_lag
from sard.logs import configure_logging

ROOT = Path(__file__).resolve().parents[1]

SHARED = ROOT.parent / "shared"
FRAME = SHARED / "data/aerial/uav-sar-mountains-beaches/images"


def _p(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float("nan")


async def one_round(det: Detector | None, frame: np.ndarray, seconds: float) -> dict[str, Any]:
    lags: list[float] = []
    rtts: list[float] = []
    frames = 0
    stop = asyncio.Event()

    async def infer() -> None:
        nonlocal frames
        if det is None:
            return
        async with DetectorExecutor(det.detect) as ex:
            while not stop.is_set():
                await ex.detect(frame)
                frames += 1

    async def echo() -> None:
        loop = asyncio.get_running_loop()
        a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        a.setblocking(False)
        b.setblocking(False)
        try:
            while not stop.is_set():
                t0 = time.perf_counter()
                await loop.sock_sendto(a, b"ping", b.getsockname())
                data, addr = await loop.sock_recvfrom(b, 64)
                await loop.sock_sendto(b, data, addr)
                await loop.sock_recvfrom(a, 64)
                rtts.append(time.perf_counter() - t0)
                await asyncio.sleep(0.02)
        finally:
            a.close()
            b.close()

    async with asyncio.TaskGroup() as tg:
        tasks = [tg.create_task(infer()), tg.create_task(echo()),
                 tg.create_task(measure_loop_lag(lags.append))]  # fmt: skip
        await asyncio.sleep(seconds)
        stop.set()
        tasks[2].cancel()
    return {
        "detector": det is not None,
        "frames_per_s": round(frames / seconds, 2),
        "lag_ms_p50": round(1e3 * _p(lags, 0.5), 2),
        "lag_ms_p99": round(1e3 * _p(lags, 0.99), 2),
        "lag_ms_max": round(1e3 * max(lags), 2),
        "udp_rtt_ms_p50": round(1e3 * _p(rtts, 0.5), 3),
        "udp_rtt_ms_p99": round(1e3 * _p(rtts, 0.99), 3),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(SHARED / "models/yolox_nano_coco_dyn.onnx"))
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 2)
    args = ap.parse_args()
    configure_logging("warning", stream=sys.stderr)
    frame = np.asarray(cv2.imread(str(sorted(FRAME.glob("beach*.jpg"))[0])), np.uint8)
    det = Detector.load(args.model, input_size=640, threads=args.threads,
                        settings=Settings(tiling="off"))  # fmt: skip
    rows: dict[str, list[dict[str, Any]]] = {"loaded": [], "idle": []}
    for _ in range(args.rounds):
        for name, d in (("loaded", det), ("idle", None)):
            row = asyncio.run(one_round(d, frame, args.seconds))
            rows[name].append(row)
            print(json.dumps(row), flush=True)

    def med(name: str, key: str) -> float:
        return float(statistics.median(r[key] for r in rows[name]))

    summary = {
        "threads": args.threads,
        "cpus": os.cpu_count(),
        "seconds_per_round": args.seconds,
        "rounds": args.rounds,
        **{
            f"{k}@{name}": med(name, k)
            for name in rows
            for k in ("frames_per_s", "lag_ms_p50", "lag_ms_p99", "udp_rtt_ms_p99")
        },
    }
    print(json.dumps({"summary": summary}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
