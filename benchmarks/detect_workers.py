"""Frames in parallel or cores per frame: one detector thread × 2 intra-op threads against two
detector threads × 1, back to back on one 1920x1080 frame (docs/detection.md, "Executor").

    nice -n 5 .venv/bin/python benchmarks/detect_workers.py [--frames 16] [--rounds 3]

This is what the removed ``detect.workers`` would have bought on a 2-core computer: the same
cores, frames in parallel instead of each frame on both cores. Rounds alternate the two ways so
the machine's background load hits both alike. Prints frames/s (wall) and the median time a
frame takes (its latency) per round.
"""

from __future__ import annotations

import argparse
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from sard.detect.detector import Detector, Settings
from sard.detect.store import BUNDLED_MODELS


def one_round(det: Detector, workers: int, frame: np.ndarray, frames: int) -> tuple[float, float]:
    """(frames/s, median ms per frame) of ``frames`` frames on ``workers`` detector threads."""
    took: list[float] = []

    def one(_: int) -> None:
        t = time.perf_counter()
        det.detect(frame)
        took.append(time.perf_counter() - t)

    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(one, range(workers)))  # warm-up: each thread's letterbox buffers
        took.clear()
        t0 = time.perf_counter()
        list(pool.map(one, range(frames)))
        wall = time.perf_counter() - t0
    return frames / wall, 1e3 * statistics.median(took)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(BUNDLED_MODELS["rgb"]))
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    frame = np.random.default_rng(0).integers(0, 255, (1080, 1920, 3), dtype=np.uint8)
    ways = {
        "1 worker x 2 threads": (1, Detector.load(Path(args.model), threads=2,
                                                  settings=Settings(tiling="off"))),
        "2 workers x 1 thread": (2, Detector.load(Path(args.model), threads=1,
                                                  settings=Settings(tiling="off"))),
    }  # fmt: skip
    rows: dict[str, list[tuple[float, float]]] = {name: [] for name in ways}
    for _ in range(args.rounds):
        for name, (workers, det) in ways.items():
            rows[name].append(one_round(det, workers, frame, args.frames))
    for name, got in rows.items():
        fps = ", ".join(f"{r[0]:.2f}" for r in got)
        ms = ", ".join(f"{r[1]:.0f}" for r in got)
        print(f"{name}: frames/s {fps}; median ms per frame {ms}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
