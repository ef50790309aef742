"""Latency of a detector: ``session.run`` alone next to the whole ``detect()`` call.

Each ``detect()`` records its own ``session.run`` time, so pre+post overhead is measured inside
the very same call (``detect_ms - run_ms``) rather than across runs that the shared CPU makes
noisy. ``run_only`` additionally times bare ``session.run`` on a prepared blob, interleaved
with the ``detect()`` calls.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from sard.detect.detector import Detector
from sard.detect.preprocess import ImageArray


@dataclass(frozen=True, slots=True)
class BenchRow:
    model: str
    size: int
    mode: str
    tiling: str
    passes: int
    runs: int
    run_ms_median: float
    run_ms_p90: float
    detect_ms_median: float
    detect_ms_p90: float
    overhead_ms_median: float
    overhead_pct: float
    """pre+post as a share of ``session.run`` time within the same detect() calls."""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else float("nan")


def _p90(values: list[float]) -> float:
    return float(np.percentile(values, 90)) if values else float("nan")


def bench(
    detector: Detector,
    frame: ImageArray,
    *,
    tiling: str = "off",
    runs: int = 20,
    warmup: int = 3,
    mode: str = "fp32",
    model: str | None = None,
    alt_m: float | None = None,
    hfov_deg: float | None = None,
) -> BenchRow:
    """Warm up, then alternate bare ``session.run`` and ``detect()`` ``runs`` times each."""
    blob = np.zeros((1, 3, detector.input_size, detector.input_size), np.float32)
    lb = detector._letterboxer()
    blob[...] = lb(frame)[0]
    for _ in range(warmup):
        detector.run(blob)
        detector.detect(frame, alt_m, hfov_deg, tiling=tiling)
    run_ms: list[float] = []
    detect_ms: list[float] = []
    overhead_ms: list[float] = []
    passes = 1
    for _ in range(runs):
        t0 = time.perf_counter()
        detector.run(blob)
        run_ms.append((time.perf_counter() - t0) * 1e3)
        result = detector.detect(frame, alt_m, hfov_deg, tiling=tiling)
        passes = result.tiles
        detect_ms.append(result.ms)
        overhead_ms.append(result.ms - result.run_ms)
    in_run = [d - o for d, o in zip(detect_ms, overhead_ms, strict=True)]
    return BenchRow(
        model=model or detector.path.name,
        size=detector.input_size,
        mode=mode,
        tiling=tiling,
        passes=passes,
        runs=runs,
        run_ms_median=_median(run_ms),
        run_ms_p90=_p90(run_ms),
        detect_ms_median=_median(detect_ms),
        detect_ms_p90=_p90(detect_ms),
        overhead_ms_median=_median(overhead_ms),
        overhead_pct=100.0 * _median(overhead_ms) / max(_median(in_run), 1e-9),
    )
