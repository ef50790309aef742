"""The latest-frame reader: drops, offline detection, reconnect and backoff, stop and crash.

The reader's logic is driven through a scripted `FrameSource` and a `FakeClock`, so the
offline threshold and the backoff schedule are checked to the millisecond without sleeping;
the real sources' cuts are in test_camera_rtsp.py and test_camera_files.py.
"""

from __future__ import annotations

import asyncio
import queue
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from pathlib import Path

import numpy as np
import pytest
from camera_support import FakeClock, level_of, poll, write_folder
from hypothesis import given
from hypothesis import strategies as st
from structlog.testing import capture_logs

from sard.camera import (
    CameraUnavailable,
    FrameReader,
    Grabbed,
    RestartPolicy,
    offline_after_s,
    open_source,
    opened,
)
from sard.config.camera import CameraConfig
from sard.errors import RuntimeFailure


class ScriptedSource:
    """A source that does what the test tells it, one command per ``read``."""

    kind = "scripted"
    description = "scripted://cam"
    pace_hz: float | None = None

    def __init__(self, clock: FakeClock, fail_open: bool = False) -> None:
        self.clock = clock
        self.fail_open = fail_open
        self.commands: queue.Queue[str] = queue.Queue()
        self.opens = 0
        self.closes = 0

    def open(self) -> None:
        self.opens += 1
        if self.fail_open:
            raise CameraUnavailable("scripted://cam: connection refused")

    def read(self) -> Grabbed | None:
        command = self.commands.get(timeout=30)
        if command == "frame":
            return Grabbed(np.zeros((4, 4, 3), np.uint8), self.clock.monotonic())
        if command == "lost":
            raise CameraUnavailable("scripted://cam: stream lost")
        if command == "boom":
            raise ZeroDivisionError("a bug in a source")
        return None  # "end"

    def close(self) -> None:
        self.closes += 1


@contextmanager
def scripted_reader(
    fps: float = 10.0, retry: float = 1.5, fail_open: bool = False, block_after: int | None = None
) -> Iterator[tuple[FrameReader, ScriptedSource, FakeClock]]:
    clock = FakeClock(block_after=block_after)
    source = ScriptedSource(clock, fail_open=fail_open)
    reader = FrameReader(source, fps=fps, retry_interval_s=retry, retry_max_s=30, clock=clock)
    reader.start()
    try:
        yield reader, source, clock
    finally:
        source.commands.put("end")  # unblock a read so the thread can see the stop
        reader.close()


@asynccontextmanager
async def scripted_reader_async(
    fps: float = 10.0,
) -> AsyncIterator[tuple[FrameReader, ScriptedSource, FakeClock]]:
    """`scripted_reader` for async tests: closed with `aclose`, which never blocks the loop."""
    clock = FakeClock()
    source = ScriptedSource(clock)
    reader = FrameReader(source, fps=fps, retry_interval_s=1.5, retry_max_s=30, clock=clock)
    await asyncio.to_thread(reader.start)
    try:
        yield reader, source, clock
    finally:
        source.commands.put("end")
        await reader.aclose()


def frame_now(reader: FrameReader, source: ScriptedSource, after: int) -> int:
    source.commands.put("frame")
    frame = reader.wait_frame(after, 10)
    assert frame is not None
    return frame.seq


def test_offline_after_two_seconds_or_two_frame_periods() -> None:
    assert offline_after_s(30) == 2.0
    assert offline_after_s(1) == 2.0
    assert offline_after_s(0.5) == 4.0


@pytest.mark.parametrize(("fps", "threshold"), [(10.0, 2.0), (0.5, 4.0)])
def test_offline_exactly_at_the_threshold(fps: float, threshold: float) -> None:
    with scripted_reader(fps=fps) as (reader, source, clock):
        assert poll(lambda: reader.state().reason == "waiting for the first frame", 5) is not None
        frame_now(reader, source, 0)
        assert reader.state().online
        clock.advance(threshold - 0.01)
        assert reader.state().online
        clock.advance(0.02)
        state = reader.state()
        assert not state.online
        assert state.reason == f"no frame for {threshold + 0.01:.1f} s"
        assert state.last_frame_age_s == pytest.approx(threshold + 0.01)
        frame_now(reader, source, 1)
        assert reader.state().online


def test_measured_fps_and_counters() -> None:
    with scripted_reader() as (reader, source, clock):
        seq = 0
        for _ in range(6):
            seq = frame_now(reader, source, seq)
            clock.advance(0.1)
        state = reader.state()
    assert state.fps == pytest.approx(10.0)
    assert (state.frames_in, state.frames_dropped, state.restarts) == (6, 0, 0)
    assert state.source == "scripted://cam" and state.kind == "scripted"


def test_lost_source_reconnects_after_the_retry_interval() -> None:
    with scripted_reader(retry=1.5) as (reader, source, clock):
        frame_now(reader, source, 0)
        source.commands.put("lost")
        assert poll(lambda: source.opens == 2, 10) is not None
        assert clock.waits == [1.5]  # reconnected exactly one retry interval after the loss
        seq = frame_now(reader, source, 1)
        state = reader.state()
        assert state.online and state.restarts == 1 and seq == 2
        assert source.closes >= 1  # the lost capture was released before reopening


def test_refused_source_reports_why_and_when_it_retries() -> None:
    with (
        capture_logs() as logs,
        scripted_reader(retry=1.5, fail_open=True, block_after=2) as (reader, _source, clock),
    ):
        assert clock.blocked.wait(10)
        state = reader.state()
    assert not state.online
    assert state.reason == "scripted://cam: connection refused"
    assert state.restarts == 3 and state.retry_in_s == pytest.approx(1.5)
    # the journal gets one warning per reason and one line per new delay, not one per retry
    warnings = [e for e in logs if e["log_level"] == "warning"]
    assert [e["event"] for e in warnings] == ["camera_lost"]
    retries = [e for e in logs if e["event"] == "camera_retry" and e["log_level"] != "debug"]
    assert len(retries) == 1 and retries[0]["delay_s"] == 1.5


def test_backoff_after_five_restarts_in_sixty_seconds() -> None:
    with scripted_reader(retry=1.0, fail_open=True, block_after=11) as (_reader, source, clock):
        assert clock.blocked.wait(10)
    # five quick retries, then doubling to the 30 s cap; by then the first restarts have left
    # the 60 s window and the reader is quick again
    assert clock.waits == [1, 1, 1, 1, 1, 2, 4, 8, 16, 30, 1]
    assert source.opens == 12


@given(
    retry=st.floats(0.1, 10),
    cap=st.floats(10, 300),
    gaps=st.lists(st.floats(0, 100), min_size=1, max_size=40),
)
def test_restart_policy_bounds(retry: float, cap: float, gaps: list[float]) -> None:
    policy = RestartPolicy(retry, cap)
    now = 0.0
    times: list[float] = []
    for gap in gaps:
        now += gap
        times.append(now)
        delay = policy.next_delay(now)
        recent = sum(1 for t in times if t > now - 60)
        assert retry <= delay <= max(cap, retry)
        if recent <= 5:
            assert delay == retry
        else:
            assert delay == min(retry * 2 ** (recent - 5), cap)


async def test_slow_consumer_gets_the_latest_frame_and_drops_are_counted(tmp_path: Path) -> None:
    levels = [(i * 8) % 250 for i in range(30)]
    folder = write_folder(tmp_path / "imgs", levels)
    async with opened(lambda: open_source(CameraConfig(source=str(folder), fps=60))) as reader:
        got = []
        seq = 0
        while (frame := await reader.latest(seq)) is not None:  # None: the folder ended
            assert frame.seq > seq
            assert level_of(frame.image) == pytest.approx(levels[frame.seq - 1], abs=1)
            got.append(frame.seq)
            seq = frame.seq
            await asyncio.sleep(0.05)  # detection is slower than the camera
        state = reader.state()
    assert state.ended and state.frames_in == 30
    assert got[-1] == 30  # the newest frame is never lost
    assert len(got) < 30  # the consumer did not see every frame…
    assert state.frames_dropped == 30 - len(got)  # …and each one it missed is counted


async def test_latest_times_out_with_none_and_leaves_no_waiter() -> None:
    async with scripted_reader_async() as (reader, _source, _clock):
        assert await reader.latest(0, timeout=0.05) is None
        assert reader._waiters == []


async def test_close_wakes_a_waiting_consumer() -> None:
    async with scripted_reader_async() as (reader, source, _clock):
        waiter = asyncio.create_task(reader.latest())
        await asyncio.sleep(0.01)
        closer = asyncio.create_task(reader.aclose())
        assert await asyncio.wait_for(waiter, 2) is None
        source.commands.put("end")
        await asyncio.wait_for(closer, 5)
        assert reader.state().reason == "closed"


async def test_frames_iterates_until_the_end() -> None:
    async with scripted_reader_async() as (reader, source, _clock):
        for _ in range(3):
            source.commands.put("frame")
            await asyncio.sleep(0.02)
        source.commands.put("end")
        seqs = [f.seq async for f in reader.frames()]
        assert reader.ended
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        assert await reader.latest(3, timeout=0.05) is None
        assert loop.time() - t0 >= 0.05  # it waited out the timeout: a poller does not spin
    assert seqs and seqs[-1] == 3


async def test_a_bug_in_the_reader_reaches_the_consumer() -> None:
    async with scripted_reader_async() as (reader, source, _clock):
        source.commands.put("boom")
        with pytest.raises(RuntimeFailure, match="crashed: ZeroDivisionError"):
            await reader.latest(0, timeout=5)
        assert reader.state().reason.startswith("reader crashed")
        with pytest.raises(RuntimeFailure):
            reader.wait_frame(0, 1)


def test_start_twice_is_refused() -> None:
    with scripted_reader() as (reader, _source, _clock), pytest.raises(RuntimeError):
        reader.start()
