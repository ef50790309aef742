"""The daemon's detector thread: one frame at a time, off the event loop.

`Detector.detect` runs in a dedicated one-thread ``ThreadPoolExecutor`` (onnxruntime releases
the GIL, so the loop stays responsive; the session's own ``detect.threads`` spread each run over
the cores). The daemon awaits each frame before it takes the next, and the camera reader keeps
only its newest frame, so a camera faster than the detector costs skipped frames (counted at the
camera), never a queue: there is no waiting room here. Calls take turns: one made while an
earlier call still runs — its caller gave up on it, the daemon's stuck-inference timeout —
waits for it (`sard.service.inference` replaces an executor that stays stuck).
"""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from sard.detect.detector import DetectResult


@dataclass(frozen=True, slots=True)
class ExecutorStats:
    submitted: int
    completed: int
    failed: int
    running: int
    """1 while a call runs on the thread (also one whose caller gave up on it), else 0."""


class DetectorExecutor:
    """``await ex.detect(frame, alt_m=…, hfov_deg=…)`` runs ``detect`` (`Detector.detect`) on
    the executor's thread and gives its `DetectResult` (see the module doc)."""

    def __init__(self, detect: Callable[..., DetectResult], name: str = "sard-detect") -> None:
        self._detect = detect
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=name)
        self._turn = asyncio.Lock()
        self._running: asyncio.Future[DetectResult] | None = None
        self._closed = False
        self.submitted = self.completed = self.failed = 0

    def stats(self) -> ExecutorStats:
        running = int(self._running is not None and not self._running.done())
        return ExecutorStats(self.submitted, self.completed, self.failed, running)

    async def detect(self, frame: Any, /, **kwargs: Any) -> DetectResult:
        """Run ``frame`` once the thread is free; a caller that is cancelled (a timeout) stops
        waiting, the call itself runs to its end."""
        if self._closed:
            raise RuntimeError("executor is closed")
        async with self._turn:
            if self._running is not None:
                await asyncio.wait({self._running})  # never cancels the call it waits for
            if self._closed:
                raise RuntimeError("executor is closed")
            call = functools.partial(self._detect, frame, **kwargs)
            work = asyncio.get_running_loop().run_in_executor(self._pool, call)
            work.add_done_callback(self._finished)
            self._running = work
            self.submitted += 1
        return await asyncio.shield(work)

    def _finished(self, work: asyncio.Future[DetectResult]) -> None:
        if self._running is work:
            self._running = None
        if work.cancelled() or work.exception() is not None:
            self.failed += 1
        else:
            self.completed += 1

    async def aclose(self) -> None:
        """Refuse new frames, let the running one finish, and join the thread (which ends with
        that call even when this wait is given up on: a stuck call at shutdown)."""
        self._closed = True
        self._pool.shutdown(wait=False)
        if self._running is not None:
            await asyncio.wait({self._running})
        await asyncio.to_thread(self._pool.shutdown, wait=True)  # the join, off the loop

    async def __aenter__(self) -> DetectorExecutor:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()
