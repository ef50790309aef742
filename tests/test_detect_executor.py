"""The detector executor: one frame at a time on one thread, errors propagated, clean close."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from sard.detect.detector import Detector, DetectResult, Settings
from sard.detect.executor import DetectorExecutor
from sard.detect.synthetic import constant_head_model, tiny_manifest
from sard.detect.tiling import TilePlan


def _result(n: int) -> DetectResult:
    """A result that says which frame it was (``ms``)."""
    return DetectResult([], TilePlan((), True, 1, 1, "off", None), float(n), 0.0)


class Gate:
    """A detect function that blocks until released, recording what it ran and on which
    threads (it stands in for `Detector.detect`: the executor only passes its value on)."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.started = threading.Event()
        self.ran: list[int] = []
        self.threads: set[str] = set()

    def __call__(self, frame: int, *, scale: int = 1) -> DetectResult:
        self.started.set()
        self.threads.add(threading.current_thread().name)
        assert self.release.wait(10)
        self.ran.append(frame)
        return _result(frame * scale)


async def _until(predicate: Callable[[], bool], limit_s: float = 5.0) -> None:
    """Poll state that worker threads change (no asyncio.Event can be set from there)."""
    async with asyncio.timeout(limit_s):
        while not predicate():  # noqa: ASYNC110 - the state lives in other threads
            await asyncio.sleep(0.005)


async def test_calls_take_turns_on_one_thread() -> None:
    gate = Gate()
    async with DetectorExecutor(gate) as ex:
        first = asyncio.create_task(ex.detect(1, scale=10))
        await _until(gate.started.is_set)
        second = asyncio.create_task(ex.detect(2, scale=10))
        await asyncio.sleep(0.05)
        assert gate.ran == [] and ex.stats().running == 1 and ex.stats().submitted == 1
        gate.release.set()
        results = await asyncio.gather(first, second)
    assert [r.ms for r in results] == [10, 20]
    assert gate.ran == [1, 2] and len(gate.threads) == 1
    stats = ex.stats()
    assert (stats.submitted, stats.completed, stats.failed, stats.running) == (2, 2, 0, 0)


async def test_a_call_given_up_on_still_holds_the_thread_until_it_ends() -> None:
    gate = Gate()
    async with DetectorExecutor(gate) as ex:
        with pytest.raises(TimeoutError):
            async with asyncio.timeout(0.05):
                await ex.detect(1)
        assert ex.stats().running == 1  # the stuck call runs on: the daemon's `Inference` sees it
        nxt = asyncio.create_task(ex.detect(2))
        await asyncio.sleep(0.05)
        assert not nxt.done()
        gate.release.set()
        assert (await nxt).ms == 2
    assert gate.ran == [1, 2]


async def test_errors_reach_the_caller_and_the_executor_keeps_going() -> None:
    def boom(frame: int) -> DetectResult:
        if frame == 0:
            raise ValueError("bad frame")
        return _result(frame)

    async with DetectorExecutor(boom) as ex:
        with pytest.raises(ValueError, match="bad frame"):
            await ex.detect(0)
        assert (await ex.detect(5)).ms == 5
    assert ex.stats().failed == 1


async def test_close_lets_the_running_frame_finish_and_refuses_new_ones() -> None:
    gate = Gate()
    ex = DetectorExecutor(gate)
    running = asyncio.create_task(ex.detect(1))
    await _until(gate.started.is_set)
    closing = asyncio.create_task(ex.aclose())
    await asyncio.sleep(0)
    gate.release.set()
    await closing
    assert (await running).ms == 1
    with pytest.raises(RuntimeError, match="closed"):
        await ex.detect(3)


async def test_detector_executor_runs_a_real_model(tmp_path: Path) -> None:
    def load() -> Detector:  # writing and loading a model are blocking: off the loop
        model = constant_head_model(tmp_path / "m.onnx", [[32, 32, 16, 16, 0.9, 0.9, 0.0]],
                                    manifest=tiny_manifest())  # fmt: skip
        return Detector.load(model, threads=1, settings=Settings(tiling="off"))

    det = await asyncio.to_thread(load)
    async with DetectorExecutor(det.detect) as ex:
        result = await ex.detect(np.zeros((64, 64, 3), np.uint8), alt_m=None)
    assert len(result) == 1
