"""Bounded, latest-frame-wins inference for the asyncio daemon.

Inference runs in a dedicated ``ThreadPoolExecutor`` of ``workers`` threads (onnxruntime releases
the GIL, so the loop stays responsive). At most ``workers`` frames run and at most ``workers``
more wait; a frame arriving when the waiting room is full replaces the *oldest* waiting one,
whose ``submit_latest`` call then returns ``None`` and is counted in ``dropped`` (and the
``sard_detect_dropped_frames`` metric). A camera faster than the detector therefore costs
latency of at most one frame per worker, never an unbounded queue.
"""

from __future__ import annotations

import asyncio
import functools
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Generic, TypeVar

from sard.detect import metrics
from sard.detect.detector import Detector, DetectResult

R = TypeVar("R")


@dataclass(frozen=True, slots=True)
class ExecutorStats:
    submitted: int
    completed: int
    dropped: int
    failed: int
    running: int
    waiting: int


@dataclass
class _Job(Generic[R]):
    args: tuple[Any, ...]
    kwargs: dict[str, Any]
    future: asyncio.Future[R | None]


class LatestExecutor(Generic[R]):
    """Runs ``fn(frame, **kwargs)`` in worker threads, newest frames first (see module doc)."""

    def __init__(self, fn: Callable[..., R], workers: int = 1, name: str = "sard-detect") -> None:
        if workers < 1:
            raise ValueError("workers must be ≥ 1")
        self._fn = fn
        self._workers = workers
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix=name)
        self._waiting: deque[_Job[R]] = deque()
        self._running: set[asyncio.Future[R]] = set()
        self._closed = False
        self.submitted = self.completed = self.dropped = self.failed = 0

    def stats(self) -> ExecutorStats:
        return ExecutorStats(
            self.submitted,
            self.completed,
            self.dropped,
            self.failed,
            len(self._running),
            len(self._waiting),
        )

    async def submit_latest(self, frame: Any, /, **kwargs: Any) -> R | None:
        """Run ``frame`` when a worker is free; ``None`` if a newer frame replaced it."""
        if self._closed:
            raise RuntimeError("executor is closed")
        loop = asyncio.get_running_loop()
        job: _Job[R] = _Job((frame,), kwargs, loop.create_future())
        self.submitted += 1
        if len(self._running) < self._workers:
            self._start(loop, job)
        else:
            if len(self._waiting) >= self._workers:
                self._drop(self._waiting.popleft())
            self._waiting.append(job)
        return await job.future

    def _drop(self, job: _Job[R]) -> None:
        self.dropped += 1
        metrics.DROPPED.inc()
        if not job.future.done():
            job.future.set_result(None)

    def _start(self, loop: asyncio.AbstractEventLoop, job: _Job[R]) -> None:
        call = functools.partial(self._fn, *job.args, **job.kwargs)
        work = loop.run_in_executor(self._pool, call)
        self._running.add(work)
        work.add_done_callback(functools.partial(self._finished, loop, job))

    def _finished(
        self, loop: asyncio.AbstractEventLoop, job: _Job[R], work: asyncio.Future[R]
    ) -> None:
        self._running.discard(work)
        if work.cancelled():
            job.future.cancel()
        elif (err := work.exception()) is not None:
            self.failed += 1
            if not job.future.done():
                job.future.set_exception(err)
        else:
            self.completed += 1
            if not job.future.done():
                job.future.set_result(work.result())
        while self._waiting and not self._closed:
            nxt = self._waiting.popleft()
            if not nxt.future.done():  # its caller may have been cancelled meanwhile
                self._start(loop, nxt)
                break

    async def aclose(self) -> None:
        """Drop waiting frames, let running ones finish, and join the worker threads."""
        self._closed = True
        while self._waiting:
            self._drop(self._waiting.popleft())
        if self._running:
            await asyncio.gather(*self._running, return_exceptions=True)
        self._pool.shutdown(wait=True)

    async def __aenter__(self) -> LatestExecutor[R]:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()


class DetectorExecutor(LatestExecutor[DetectResult]):
    """`LatestExecutor` over `Detector.detect`: ``await ex.submit_latest(frame, alt_m=…,
    hfov_deg=…)`` gives a `DetectResult`, or ``None`` for a dropped frame. Total CPU use is
    ``workers × detect.threads`` (the session's intra-op threads)."""

    def __init__(self, detector: Detector, workers: int = 1) -> None:
        super().__init__(detector.detect, workers, name="sard-detect")
        self.detector = detector
