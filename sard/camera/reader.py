"""The latest-frame reader: one thread per source that keeps only the newest frame.

Detection is slower than most cameras, and a frame queued behind others is a frame of the
past: the drone has moved on and the pose it is matched with is stale. So the reader thread
reads the source as fast as it produces (or at the pace of a file), and every frame replaces
the previous one; a frame replaced before any consumer took it is *dropped* and counted.

The reader also owns the source's life: it opens it, notices it is lost (the source raises
`CameraUnavailable`: a closed connection, a read timeout, an unplugged device, a vanished
file), and reconnects after `retry_interval_s`, waiting longer (doubling, up to `retry_max_s`)
once it has restarted more than 5 times in 60 s. *Offline* is judged by the frames alone: no
frame for max(2/fps, 2 s) — a stream that is connected but frozen is offline too.

Consumers are asyncio code (`latest`, `frames`) or threads (`wait_frame`); the reader never
touches an event loop except to wake a waiter with ``call_soon_threadsafe``.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import threading
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import structlog

from sard.camera.source import (
    SYSTEM_CLOCK,
    CameraUnavailable,
    Clock,
    FrameSource,
    Grabbed,
    Image,
    offline_after_s,
)
from sard.errors import RuntimeFailure

log = structlog.get_logger(__name__)

RESTART_WINDOW_S = 60.0
FREE_RESTARTS = 5
"""Restarts within `RESTART_WINDOW_S` that wait only `retry_interval_s`; later ones back off."""
FPS_WINDOW = 30
"""Frames over which the measured frame rate is averaged."""
JOIN_TIMEOUT_S = 15.0
"""How long `close` waits for the reader thread (a blocked read ends at its timeout)."""


class RestartPolicy:
    """How long to wait before the next reconnect, given the restarts of the last minute.

    Pure logic on the times it is told: restarts 1…5 within 60 s wait ``retry_interval_s``;
    the n-th (n > 5) waits ``retry_interval_s · 2^(n-5)``, at most ``retry_max_s``. Old restarts
    leave the window, so a source that has been stable for a minute is retried quickly again.
    """

    def __init__(
        self,
        retry_interval_s: float,
        retry_max_s: float,
        *,
        window_s: float = RESTART_WINDOW_S,
        free_restarts: int = FREE_RESTARTS,
    ) -> None:
        self.retry_interval_s = retry_interval_s
        self.retry_max_s = max(retry_max_s, retry_interval_s)
        self.window_s = window_s
        self.free_restarts = free_restarts
        self._times: deque[float] = deque()

    def recent(self, now: float) -> int:
        """Restarts within the window ending at ``now``."""
        while self._times and self._times[0] <= now - self.window_s:
            self._times.popleft()
        return len(self._times)

    def next_delay(self, now: float) -> float:
        """Record a restart at ``now``; return the seconds to wait before it."""
        self._times.append(now)
        n = self.recent(now)
        if n <= self.free_restarts:
            return self.retry_interval_s
        return min(self.retry_interval_s * 2.0 ** (n - self.free_restarts), self.retry_max_s)


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera frame: a read-only BGR image, its sequence number and capture time.

    ``seq`` counts frames this reader produced (1, 2, …, across reconnects); a gap between two
    frames a consumer got is the number dropped in between. ``t_capture`` is monotonic seconds
    (``time.monotonic()``, the telemetry's clock) taken right after the frame was grabbed.
    The image is shared by every consumer and marked read-only: copy before drawing on it.
    """

    image: Image
    seq: int
    t_capture: float
    source: str

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])


MAX_SIZE_FACTOR = 2
"""A frame wider or taller than this many times the configured size is refused."""


@dataclass(frozen=True, slots=True)
class CameraState:
    """A snapshot for health and metrics."""

    source: str
    kind: str
    online: bool
    reason: str
    """Empty when online; else why not (``waiting for the first frame``, the last error…)."""
    fps: float
    """Measured over the last frames (0 when offline)."""
    frames_in: int
    frames_dropped: int
    restarts: int
    last_frame_age_s: float | None
    retry_in_s: float | None
    ended: bool
    frames_refused: int = 0
    """Frames far larger than the configured size (`MAX_SIZE_FACTOR`), dropped unseen."""

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _wake(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


class FrameReader:
    """Runs one `FrameSource` in a thread and hands out its latest frame."""

    def __init__(
        self,
        source: FrameSource,
        *,
        fps: float,
        retry_interval_s: float = 2.0,
        retry_max_s: float = 30.0,
        clock: Clock = SYSTEM_CLOCK,
        expected_size: tuple[int, int] | None = None,
    ) -> None:
        self.source = source
        self.expected_size = expected_size
        """(width, height) from the config: frames more than `MAX_SIZE_FACTOR` times larger on
        either side are refused (a 16384² stream took RSS to 2.8 GB while health said ok)."""
        self._refused = 0
        self._refused_why = ""
        self._refused_at: float | None = None
        self.offline_after_s = offline_after_s(fps)
        self._clock = clock
        self._policy = RestartPolicy(retry_interval_s, retry_max_s)
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._waiters: list[tuple[asyncio.AbstractEventLoop, asyncio.Future[None]]] = []
        self._frame: Frame | None = None
        self._taken_seq = 0
        self._seq = 0
        self._dropped = 0
        self._restarts = 0
        self._times: deque[float] = deque(maxlen=FPS_WINDOW)
        self._connected = False
        self._reason = "not started"
        self._retry_at: float | None = None
        self._ended = False
        self._closed = False
        self._failure: BaseException | None = None

    # --- lifecycle -------------------------------------------------------------------------

    def start(self) -> FrameReader:
        """Start the reader thread (once)."""
        if self._thread is not None:
            raise RuntimeError("FrameReader already started")
        self._reason = "connecting"
        self._thread = threading.Thread(
            target=self._run, name=f"camera-reader {self.source.description}", daemon=True
        )
        self._thread.start()
        return self

    def _request_stop(self) -> None:
        self._stop.set()
        with self._cond:
            self._closed = True
            self._notify_locked()

    def close(self, timeout: float = JOIN_TIMEOUT_S) -> None:
        """Stop the thread and join it (a blocked read ends at its timeout)."""
        self._request_stop()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise RuntimeFailure(
                    f"camera reader for {self.source.description} did not stop in {timeout:g} s"
                )

    async def aclose(self, timeout: float = JOIN_TIMEOUT_S) -> None:  # noqa: ASYNC109  (mirrors close)
        """`close` without blocking the event loop."""
        self._request_stop()
        thread = self._thread
        if thread is None:
            return
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        # A thread has no awaitable exit; poll it (a few iterations: a stop ends waits at once).
        while thread.is_alive() and loop.time() < deadline:  # noqa: ASYNC110
            await asyncio.sleep(0.01)
        if thread.is_alive():  # (a join here would block the loop: the poll above is the join)
            raise RuntimeFailure(
                f"camera reader for {self.source.description} did not stop in {timeout:g} s"
            )

    def __enter__(self) -> FrameReader:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    async def __aenter__(self) -> FrameReader:
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.aclose()

    # --- consumers -------------------------------------------------------------------------

    async def latest(self, after_seq: int = 0, timeout: float | None = None) -> Frame | None:  # noqa: ASYNC109
        """The newest frame with ``seq > after_seq``, waiting up to ``timeout`` s for one.

        None when ``timeout`` passed without one — also after a non-looping file or folder
        ended, so a polling consumer does not spin (check `ended`); with ``timeout=None`` it
        waits until a frame comes, the source ends, or the reader is closed (then None at
        once). Raises `RuntimeFailure` if the reader thread crashed (a bug, not a camera
        problem).
        """
        loop = asyncio.get_running_loop()
        deadline = None if timeout is None else loop.time() + timeout
        while True:
            with self._cond:
                frame = self._take_locked(after_seq)
                if frame is not None:
                    return frame
                self._raise_if_failed_locked()
                if self._closed or (self._ended and deadline is None):
                    return None
                remaining = None if deadline is None else deadline - loop.time()
                if remaining is not None and remaining <= 0:
                    return None
                fut: asyncio.Future[None] = loop.create_future()
                waiter = (loop, fut)
                self._waiters.append(waiter)
            try:
                async with asyncio.timeout(remaining):
                    await fut
            except TimeoutError:
                return None
            finally:
                with self._cond:
                    if waiter in self._waiters:
                        self._waiters.remove(waiter)

    async def frames(self) -> AsyncIterator[Frame]:
        """Each newest frame once, until the source ends or the reader is closed."""
        seq = 0
        while (frame := await self.latest(seq)) is not None:
            seq = frame.seq
            yield frame

    @property
    def ended(self) -> bool:
        """True once a non-looping file or folder gave its last frame (or the reader crashed)."""
        with self._cond:
            return self._ended

    def wait_frame(self, after_seq: int = 0, timeout: float | None = None) -> Frame | None:
        """`latest` for threads and synchronous code (blocks), with the same rules."""
        with self._cond:
            self._cond.wait_for(
                lambda: (
                    (self._frame is not None and self._frame.seq > after_seq)
                    or (self._ended and timeout is None)
                    or self._closed
                    or self._failure is not None
                ),
                timeout,
            )
            frame = self._take_locked(after_seq)
            if frame is None:
                self._raise_if_failed_locked()
            return frame

    def state(self) -> CameraState:
        """Online/offline with the reason, measured fps, counters; computed at call time."""
        now = self._clock.monotonic()
        with self._cond:
            last = self._times[-1] if self._times else None
            age = None if last is None else max(0.0, now - last)
            online = (
                self._connected
                and not self._ended
                and not self._closed
                and age is not None
                and age <= self.offline_after_s
            )
            if online:
                reason = ""
            elif self._closed:
                reason = "closed"
            elif self._refused_at is not None and now - self._refused_at <= self.offline_after_s:
                reason = self._refused_why
            elif self._connected and age is not None:
                reason = f"no frame for {age:.1f} s"
            else:
                reason = self._reason
            fps = 0.0
            if online and len(self._times) >= 2 and self._times[-1] > self._times[0]:
                fps = (len(self._times) - 1) / (self._times[-1] - self._times[0])
            retry_in = None
            if self._retry_at is not None and not self._connected:
                retry_in = max(0.0, self._retry_at - now)
            return CameraState(
                source=self.source.description,
                kind=self.source.kind,
                online=online,
                reason=reason,
                fps=fps,
                frames_in=self._seq,
                frames_dropped=self._dropped,
                restarts=self._restarts,
                last_frame_age_s=age,
                retry_in_s=retry_in,
                ended=self._ended,
                frames_refused=self._refused,
            )

    # --- internals (the lock is held in *_locked) ------------------------------------------

    def _take_locked(self, after_seq: int) -> Frame | None:
        frame = self._frame
        if frame is None or frame.seq <= after_seq:
            return None
        self._taken_seq = max(self._taken_seq, frame.seq)
        return frame

    def _raise_if_failed_locked(self) -> None:
        if self._failure is not None:
            raise RuntimeFailure(
                f"camera reader for {self.source.description} crashed: {self._failure!r}"
            ) from self._failure

    def _notify_locked(self) -> None:
        self._cond.notify_all()
        waiters, self._waiters = self._waiters, []
        for loop, fut in waiters:
            with contextlib.suppress(RuntimeError):  # that loop closed: nobody waits any more
                loop.call_soon_threadsafe(_wake, fut)

    def _publish(self, grabbed: Grabbed) -> None:
        grabbed.image.flags.writeable = False
        with self._cond:
            if self._frame is not None and self._frame.seq > self._taken_seq:
                self._dropped += 1
            self._seq += 1
            self._frame = Frame(
                grabbed.image, self._seq, grabbed.t_capture, self.source.description
            )
            self._times.append(grabbed.t_capture)
            self._notify_locked()

    def _oversized(self, grabbed: Grabbed) -> bool:
        if self.expected_size is None:
            return False
        (want_w, want_h), (h, w) = self.expected_size, grabbed.image.shape[:2]
        if w <= MAX_SIZE_FACTOR * want_w and h <= MAX_SIZE_FACTOR * want_h:
            return False
        why = f"refusing {w}x{h} frames (configured {want_w}x{want_h})"
        with self._cond:
            self._refused += 1
            self._refused_at = self._clock.monotonic()
            first = why != self._refused_why
            self._refused_why = why
        if first:
            log.warning("camera_frame_refused", source=self.source.description, reason=why)
        return True

    def _set(self, *, connected: bool, reason: str) -> None:
        with self._cond:
            self._connected = connected
            self._reason = reason
            self._notify_locked()

    def _run(self) -> None:
        desc = self.source.description
        try:
            self._supervise()
        except Exception as exc:  # a bug: surface it to consumers instead of retrying forever
            log.exception("camera_reader_crashed", source=desc)
            with self._cond:
                self._failure = exc
                self._ended = True
                self._connected = False
                self._reason = f"reader crashed: {exc!r}"
                self._notify_locked()
        finally:
            self.source.close()

    def _supervise(self) -> None:
        desc = self.source.description
        last_error = ""  # a camera that stays away is logged once per reason, not per retry
        last_delay = 0.0
        while not self._stop.is_set():
            ended = False
            try:
                self.source.open()
                self._set(connected=True, reason="waiting for the first frame")
                log.info("camera_open", source=desc, kind=self.source.kind)
                last_error = ""
                ended = self._pump()
            except CameraUnavailable as err:
                self._set(connected=False, reason=str(err))
                level = log.debug if str(err) == last_error else log.warning
                level("camera_lost", source=desc, reason=str(err), restarts=self._restarts)
                last_error = str(err)
            finally:
                self.source.close()
            if ended:
                with self._cond:
                    self._ended = True
                    self._connected = False
                    self._reason = "end of stream"
                    self._notify_locked()
                log.info("camera_ended", source=desc, frames=self._seq)
                return
            if self._stop.is_set():
                return
            now = self._clock.monotonic()
            delay = self._policy.next_delay(now)
            with self._cond:
                self._restarts += 1
                self._retry_at = now + delay
            level = log.debug if delay == last_delay else log.info
            level("camera_retry", source=desc, restarts=self._restarts, delay_s=delay)
            last_delay = delay
            if self._clock.wait(self._stop, delay):
                return

    def _pump(self) -> bool:
        """Read until the end (True), a stop request (False) or a lost source (raises)."""
        pace = self.source.pace_hz
        due: float | None = None
        while not self._stop.is_set():
            grabbed = self.source.read()
            if grabbed is None:
                return True
            if self._oversized(grabbed):
                continue
            self._publish(grabbed)
            if pace is None:
                continue
            now = self._clock.monotonic()
            due = grabbed.t_capture if due is None else due
            due += 1.0 / pace
            if due < now - 1.0:  # fell far behind (slow decode): re-anchor, don't burst
                due = now
            if due > now and self._clock.wait(self._stop, due - now):
                return False
        return False
