"""The latest-frame-wins executor: bounded waiting, drops counted, errors propagated."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from sard.detect.detector import Detector, Settings
from sard.detect.executor import DetectorExecutor, LatestExecutor
from sard.detect.synthetic import constant_head_model, tiny_manifest


class Gate:
    """A work function that blocks until released, recording what it ran."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.started = threading.Event()
        self.ran: list[int] = []

    def __call__(self, frame: int, *, scale: int = 1) -> int:
        self.started.set()
        assert self.release.wait(10)
        self.ran.append(frame)
        return frame * scale


async def _until(predicate: Callable[[], bool], limit_s: float = 5.0) -> None:
    """Poll state that worker threads change (no asyncio.Event can be set from there)."""
    async with asyncio.timeout(limit_s):
        while not predicate():  # noqa: ASYNC110 - the state lives in other threads
            await asyncio.sleep(0.005)


async def test_newer_frames_replace_older_waiting_ones() -> None:
    gate = Gate()
    async with LatestExecutor(gate, workers=1) as ex:
        first = asyncio.create_task(ex.submit_latest(1, scale=10))
        await _until(gate.started.is_set)
        waiting = [asyncio.create_task(ex.submit_latest(n, scale=10)) for n in (2, 3, 4)]
        await _until(lambda: ex.stats().dropped == 2)
        assert ex.stats().waiting == 1 and ex.stats().running == 1
        gate.release.set()
        results = await asyncio.gather(first, *waiting)
    assert results == [10, None, None, 40]
    assert gate.ran == [1, 4]
    stats = ex.stats()
    assert (stats.submitted, stats.completed, stats.dropped) == (4, 2, 2)


async def test_two_workers_two_waiting() -> None:
    gate = Gate()
    async with LatestExecutor(gate, workers=2) as ex:
        tasks = [asyncio.create_task(ex.submit_latest(n)) for n in range(1, 7)]
        await _until(lambda: ex.stats().dropped == 2)
        assert ex.stats().running == 2 and ex.stats().waiting == 2
        gate.release.set()
        results = await asyncio.gather(*tasks)
    assert sorted(r for r in results if r is not None) == [1, 2, 5, 6]


async def test_errors_reach_the_caller_and_the_loop_keeps_going() -> None:
    def boom(frame: int) -> int:
        if frame == 0:
            raise ValueError("bad frame")
        return frame

    async with LatestExecutor(boom, workers=1) as ex:
        with pytest.raises(ValueError, match="bad frame"):
            await ex.submit_latest(0)
        assert await ex.submit_latest(5) == 5
    assert ex.stats().failed == 1


async def test_close_drops_waiting_and_refuses_new_frames() -> None:
    gate = Gate()
    ex = LatestExecutor(gate, workers=1)
    running = asyncio.create_task(ex.submit_latest(1))
    await _until(gate.started.is_set)
    waiting = asyncio.create_task(ex.submit_latest(2))
    await _until(lambda: ex.stats().waiting == 1)
    closing = asyncio.create_task(ex.aclose())
    await asyncio.sleep(0)
    gate.release.set()
    await closing
    assert await running == 1
    assert await waiting is None
    with pytest.raises(RuntimeError, match="closed"):
        await ex.submit_latest(3)


async def test_detector_executor_runs_a_real_model(tmp_path: Path) -> None:
    model = constant_head_model(tmp_path / "m.onnx", [[32, 32, 16, 16, 0.9, 0.9, 0.0]],
                                manifest=tiny_manifest())  # fmt: skip
    det = Detector.load(model, threads=1, settings=Settings(tiling="off"))
    async with DetectorExecutor(det, workers=1) as ex:
        result = await ex.submit_latest(np.zeros((64, 64, 3), np.uint8), alt_m=None)
    assert result is not None and len(result) == 1
