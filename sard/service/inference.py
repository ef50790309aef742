"""The daemon's detector executor: a time budget for slow frames, a fresh executor for a
stuck one, never more than two detector threads (`Inference`)."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Any

import structlog

from sard.detect.detector import Detector, DetectResult
from sard.detect.executor import DetectorExecutor

log = structlog.get_logger("sard.service")

STUCK_INFERENCE_S = 10.0
"""One detect() call longer than this is stuck: the executor is replaced (see `Inference`)."""


class Inference:
    """The detector executor: a time budget for slow frames, replaced when one is stuck.

    The daemon submits one frame at a time, so a call that has not returned after ``stuck_s``
    is either a hang (a wedged driver, a pathological input) or a detector far too slow for its
    tile plan. A Python thread cannot be killed: the stuck executor is abandoned (it is closed
    at shutdown, within the stop deadline) and a fresh one takes the next frame — but only
    while no earlier abandoned call is still running (until then the next frames wait their
    turn behind the stuck call, `DetectorExecutor`), so there are never more than two
    detector threads (a 16 s tile plan once multiplied them, 15 → 23, with no frame done).

    The time budget, ``BUDGET_FRACTION × stuck_s`` a frame: no pass starts after it (the
    detector cuts the frame short), and the next frames' plans are capped (`tiling.cap_passes`)
    to what fits, from the time per pass of the last frame, so the whole image is still covered
    by a coarser grid; a call that times out halves the cap. While the budget bites or a call
    is stuck, `slow` says why (health degrades the model check).
    """

    BUDGET_FRACTION = 0.5

    def __init__(self, detector: Detector, stuck_s: float, on_restart: Callable[[], None]) -> None:
        self._detector = detector
        self._stuck_s = stuck_s
        self._on_restart = on_restart
        self.current = DetectorExecutor(detector.detect)
        self._abandoned: list[DetectorExecutor] = []
        self.restarts = 0
        self.max_passes: int | None = None
        """The budget's cap on passes per frame; None until a frame needs one."""
        self.slow: str | None = None

    async def detect(self, image: Any, **kwargs: Any) -> DetectResult | None:
        """The frame's detections, or None when the call timed out (it is then stuck)."""
        executor = self.current
        t0 = time.monotonic()
        try:
            async with asyncio.timeout(self._stuck_s):
                result = await executor.detect(
                    image, max_passes=self.max_passes, budget_s=self.budget_s, **kwargs
                )
        except TimeoutError:
            self._timed_out(executor)
            return None
        self._budget(result, time.monotonic() - t0)
        return result

    @property
    def budget_s(self) -> float:
        return self.BUDGET_FRACTION * self._stuck_s

    def _budget(self, result: DetectResult, took_s: float) -> None:
        per_pass = took_s / max(1, result.tiles)
        budget = self.budget_s
        cap = max(1, math.floor(budget / per_pass)) if per_pass > 0 else None
        capped = result.plan.reason in ("budget-capped", "budget-cut")
        if cap is not None and (took_s > budget or capped):
            self.max_passes = cap
        elif self.max_passes is not None and not capped:
            self.max_passes = None  # the plan fits again
        self.slow = (
            f"detector slow: {took_s:.1f} s a frame, tiling capped at {self.max_passes} "
            f"pass(es) ({per_pass * 1e3:.0f} ms each)"
            if self.max_passes is not None
            else None
        )

    def _timed_out(self, executor: DetectorExecutor) -> None:
        self.max_passes = max(1, (self.max_passes or 2) // 2)
        if executor is not self.current:
            return
        busy = [old for old in self._abandoned if old.stats().running]
        self.slow = f"detector stuck: a frame took over {self._stuck_s:g} s"
        if busy:  # an earlier call still runs: no third thread, wait for one of them
            log.warning("detector_still_stuck", after_s=self._stuck_s, threads=1 + len(busy))
            return
        self.restarts += 1
        log.error("detector_stuck", after_s=self._stuck_s, restarts=self.restarts)
        self._abandoned = [*(old for old in self._abandoned if old.stats().running), executor]
        self.current = DetectorExecutor(self._detector.detect)
        self._on_restart()

    async def __aenter__(self) -> Inference:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.current.aclose()
        for old in self._abandoned:
            # bounded: a call that is stuck for good must not hold the shutdown hostage
            try:
                await asyncio.wait_for(old.aclose(), timeout=self._stuck_s)
            except TimeoutError:
                log.error("detector_thread_abandoned", after_s=self._stuck_s)
