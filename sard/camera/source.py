"""What a frame source is, the clock it runs on, and the config-string → source factory.

A `FrameSource` is a *blocking* producer driven only by its reader thread
(`sard.camera.reader.FrameReader`): ``open()``, then ``read()`` until it returns ``None`` (end
of a non-looping file or folder) or raises `CameraUnavailable` (lost: the reader closes it and
reconnects with backoff), then ``close()``. Sources never sleep for pacing; they say how fast
they should be read (`pace_hz`) and the reader waits, so a stop request interrupts any wait.

Capture times are ``time.monotonic()`` seconds — the clock the telemetry stamps poses with — so
a frame can be matched to the drone's pose at the moment it was grabbed.
"""

from __future__ import annotations

import re
import threading
import time
from typing import Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from sard.errors import RuntimeFailure

Image = NDArray[np.uint8]
"""A BGR image, height × width × 3, as OpenCV decodes it."""


class CameraUnavailable(RuntimeFailure):
    """The source cannot be opened or stopped giving frames; the reader will reconnect."""


class Grabbed(NamedTuple):
    """One frame as a source hands it over: the image and when it was grabbed (monotonic s)."""

    image: Image
    t_capture: float


class Clock(Protocol):
    """Time for the reader: `monotonic` seconds and an interruptible wait.

    Injected so that offline detection, pacing and backoff are tested without sleeping.
    """

    def monotonic(self) -> float: ...

    def wait(self, stop: threading.Event, seconds: float) -> bool:
        """Wait up to ``seconds`` or until ``stop`` is set; True when stopped."""
        ...


class SystemClock:
    """The real clock: ``time.monotonic`` and ``Event.wait``."""

    def monotonic(self) -> float:
        return time.monotonic()

    def wait(self, stop: threading.Event, seconds: float) -> bool:
        return stop.wait(max(0.0, seconds))


SYSTEM_CLOCK = SystemClock()


class FrameSource(Protocol):
    """A blocking frame producer; only its reader thread calls it."""

    kind: str
    """``v4l2``, ``rtsp``, ``file`` or ``folder``."""

    @property
    def description(self) -> str:
        """Where frames come from, safe for logs (credentials redacted)."""
        ...

    @property
    def pace_hz(self) -> float | None:
        """How often the reader should read (frames/s), or None: as fast as frames come."""
        ...

    def open(self) -> None:
        """Connect/open; raise `CameraUnavailable` if it cannot."""
        ...

    def read(self) -> Grabbed | None:
        """The next frame; None at the end of a non-looping file/folder; `CameraUnavailable`
        when the source is lost."""
        ...

    def close(self) -> None:
        """Release the device/stream/file; safe to call when not open."""
        ...


class Capture(Protocol):
    """The part of ``cv2.VideoCapture`` sard uses (typed here because cv2 is untyped)."""

    def isOpened(self) -> bool: ...  # noqa: N802  (OpenCV's name)

    def set(self, prop: int, value: float) -> bool: ...

    def get(self, prop: int) -> float: ...

    def grab(self) -> bool: ...

    def retrieve(self) -> tuple[bool, Any]: ...

    def read(self) -> tuple[bool, Any]: ...

    def release(self) -> None: ...


_CREDENTIALS = re.compile(r"^(?P<scheme>[a-z][a-z0-9+.-]*://)[^/@]*@", re.IGNORECASE)


def redact(uri: str) -> str:
    """``rtsp://user:secret@host/x`` → ``rtsp://***@host/x`` (for logs, state and errors)."""
    return _CREDENTIALS.sub(r"\g<scheme>***@", uri)


def offline_after_s(fps: float) -> float:
    """A source is offline when no frame arrived for this long: max(2 frame periods, 2 s)."""
    return max(2.0 / fps, 2.0)
