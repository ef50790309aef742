"""RTSP streams through OpenCV's FFmpeg backend, tuned for latency rather than smoothness.

FFmpeg's demuxer options can only reach OpenCV through the process environment variable
``OPENCV_FFMPEG_CAPTURE_OPTIONS`` (``key;value|key;value``), read when a capture opens. We set
it under a lock just for the ``VideoCapture`` call and restore it after, so other captures in
the process (video files) are not affected. The options:

- ``rtsp_transport;tcp`` — RTP interleaved on the RTSP connection: no lost UDP packets, no
  NAT/firewall trouble, and a dead server is noticed at once (the connection closes);
- ``fflags;nobuffer`` and ``flags;low_delay`` — hand frames over as soon as they are decoded;
- ``probesize``/``analyzeduration`` small — open in about half a second instead of 1.5 s.

The decoder runs one thread (``CAP_PROP_N_THREADS=1``): frame-threaded decoding adds about
a frame of latency per extra thread. Open and read timeouts are passed as capture parameters so
a dead stream makes ``grab()`` return False (→ `CameraUnavailable`, reconnect) instead of
blocking the reader thread.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence

import cv2

from sard.camera.source import SYSTEM_CLOCK, CameraUnavailable, Capture, Clock, Grabbed, redact

OPTIONS_ENV = "OPENCV_FFMPEG_CAPTURE_OPTIONS"
DECODER_THREADS = 1
_ENV_LOCK = threading.Lock()


def ffmpeg_capture_options(transport: str = "tcp") -> str:
    """The ``OPENCV_FFMPEG_CAPTURE_OPTIONS`` value for a low-latency RTSP capture."""
    options = {
        "rtsp_transport": transport,
        "fflags": "nobuffer",
        "flags": "low_delay",
        "probesize": "65536",
        "analyzeduration": "500000",
    }
    return "|".join(f"{key};{value}" for key, value in options.items())


def capture_params(open_timeout_s: float, read_timeout_s: float) -> list[int]:
    """``VideoCapture`` open parameters: timeouts (ms) and one decoder thread."""
    return [
        cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
        round(open_timeout_s * 1000),
        cv2.CAP_PROP_READ_TIMEOUT_MSEC,
        round(read_timeout_s * 1000),
        cv2.CAP_PROP_N_THREADS,
        DECODER_THREADS,
    ]


def _open_ffmpeg(url: str, params: Sequence[int]) -> Capture:
    cap: Capture = cv2.VideoCapture(url, cv2.CAP_FFMPEG, list(params))
    return cap


def open_with_options(
    url: str,
    options: str,
    params: Sequence[int],
    opener: Callable[[str, Sequence[int]], Capture] = _open_ffmpeg,
) -> Capture:
    """Open ``url`` with ``OPENCV_FFMPEG_CAPTURE_OPTIONS=options`` set for this call only."""
    with _ENV_LOCK:
        before = os.environ.get(OPTIONS_ENV)
        os.environ[OPTIONS_ENV] = options
        try:
            return opener(url, params)
        finally:
            if before is None:
                del os.environ[OPTIONS_ENV]
            else:
                os.environ[OPTIONS_ENV] = before


class RtspSource:
    """An ``rtsp://`` / ``rtsps://`` stream (any codec FFmpeg decodes)."""

    kind: str = "rtsp"

    def __init__(
        self,
        url: str,
        *,
        transport: str = "tcp",
        open_timeout_s: float = 5.0,
        read_timeout_s: float = 2.0,
        clock: Clock = SYSTEM_CLOCK,
        opener: Callable[[str, Sequence[int]], Capture] = _open_ffmpeg,
    ) -> None:
        self.url = url
        self.options = ffmpeg_capture_options(transport)
        self.params = capture_params(open_timeout_s, read_timeout_s)
        self._clock = clock
        self._opener = opener
        self._cap: Capture | None = None

    @property
    def description(self) -> str:
        return redact(self.url)

    @property
    def pace_hz(self) -> float | None:
        return None  # a live stream paces itself

    def open(self) -> None:
        self.close()
        try:
            cap = open_with_options(self.url, self.options, self.params, self._opener)
        except cv2.error as err:
            raise CameraUnavailable(f"{self.description}: cannot open stream: {err}") from err
        if not cap.isOpened():
            cap.release()
            raise CameraUnavailable(f"{self.description}: cannot open stream")
        self._cap = cap

    def read(self) -> Grabbed | None:
        if self._cap is None:
            raise CameraUnavailable(f"{self.description}: not open")
        try:
            if not self._cap.grab():
                raise CameraUnavailable(f"{self.description}: stream lost")
            t_capture = self._clock.monotonic()
            ok, image = self._cap.retrieve()
        except cv2.error as err:
            raise CameraUnavailable(f"{self.description}: decode failed: {err}") from err
        if not ok or image is None:
            raise CameraUnavailable(f"{self.description}: frame could not be decoded")
        return Grabbed(image, t_capture)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
