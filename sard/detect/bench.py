"""Latency of detectors: ``session.run`` alone next to the whole ``detect()`` call.

Each ``detect()`` records its own ``session.run`` time, so pre+post overhead is measured inside
the very same call (``detect_ms - run_ms``) rather than across runs that the shared CPU makes
noisy. ``run_only`` additionally times bare ``session.run`` on a prepared blob, interleaved
with the ``detect()`` calls. `bench_interleaved` runs several configurations round-robin, so
that on a shared CPU every row sees the same load and their ratios can be compared.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from sard.detect.detector import Detector
from sard.detect.preprocess import ImageArray, InputArray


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


@dataclass(frozen=True, slots=True)
class Case:
    """One row to measure: a loaded detector, a tiling, and labels for the row."""

    detector: Detector
    tiling: str
    mode: str
    model: str


def bench_interleaved(
    cases: list[Case],
    frame: ImageArray,
    *,
    runs: int = 20,
    warmup: int = 3,
    alt_m: float | None = None,
    hfov_deg: float | None = None,
) -> list[BenchRow]:
    """Like `bench` for every case, one run of each case per round."""
    blobs = []
    for c in cases:
        blobs.append(_blob(c.detector, frame))
    for _ in range(warmup):
        for c, blob in zip(cases, blobs, strict=True):
            c.detector.run(blob)
            c.detector.detect(frame, alt_m, hfov_deg, tiling=c.tiling)
    run_ms: list[list[float]] = [[] for _ in cases]
    detect_ms: list[list[float]] = [[] for _ in cases]
    overhead_ms: list[list[float]] = [[] for _ in cases]
    passes = [1] * len(cases)
    for _ in range(runs):
        for i, (c, blob) in enumerate(zip(cases, blobs, strict=True)):
            t0 = time.perf_counter()
            c.detector.run(blob)
            run_ms[i].append((time.perf_counter() - t0) * 1e3)
            result = c.detector.detect(frame, alt_m, hfov_deg, tiling=c.tiling)
            passes[i] = result.tiles
            detect_ms[i].append(result.ms)
            overhead_ms[i].append(result.ms - result.run_ms)
    rows = []
    for i, c in enumerate(cases):
        in_run = [d - o for d, o in zip(detect_ms[i], overhead_ms[i], strict=True)]
        rows.append(
            BenchRow(
                model=c.model,
                size=c.detector.input_size,
                mode=c.mode,
                tiling=c.tiling,
                passes=passes[i],
                runs=runs,
                run_ms_median=_median(run_ms[i]),
                run_ms_p90=_p90(run_ms[i]),
                detect_ms_median=_median(detect_ms[i]),
                detect_ms_p90=_p90(detect_ms[i]),
                overhead_ms_median=_median(overhead_ms[i]),
                overhead_pct=100.0 * _median(overhead_ms[i]) / max(_median(in_run), 1e-9),
            )
        )
    return rows


def _blob(detector: Detector, frame: ImageArray) -> InputArray:
    """A copy of the full-frame pass's input: the shape `detect()` uses (square or rect)."""
    shape = detector.input_shape(frame.shape[1], frame.shape[0])
    return detector._letterboxer(shape)(frame)[0].copy()
