"""Helpers shared by the camera tests: a fake clock, small videos and images, the RTSP server."""

from __future__ import annotations

import contextlib
import selectors
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

REPO = Path(__file__).resolve().parents[1]
RTSP_SERVER = REPO / "sitl" / "rtsp_server.py"
SYSTEM_PYTHON = "/usr/bin/python3"
GST_APT = (
    "apt-get install -y --no-install-recommends python3-gi gir1.2-gst-rtsp-server-1.0 "
    "gstreamer1.0-plugins-base gstreamer1.0-plugins-good"
)


class FakeClock:
    """A monotonic clock the test moves; ``wait`` advances it instead of sleeping.

    After ``block_after`` waits it really blocks until stopped, so a reader retrying a dead
    source does not spin while the test inspects it.
    """

    def __init__(self, start: float = 1000.0, block_after: int | None = None) -> None:
        self._t = start
        self._lock = threading.Lock()
        self.waits: list[float] = []
        self.block_after = block_after
        self.blocked = threading.Event()

    def monotonic(self) -> float:
        with self._lock:
            return self._t

    def advance(self, seconds: float) -> None:
        with self._lock:
            self._t += seconds

    def wait(self, stop: threading.Event, seconds: float) -> bool:
        if stop.is_set():
            return True
        with self._lock:
            if self.block_after is not None and len(self.waits) >= self.block_after:
                blocking = True
            else:
                blocking = False
                self.waits.append(seconds)
                self._t += seconds
        if blocking:
            self.blocked.set()
            stop.wait()
        return stop.is_set()


def level_image(level: int, width: int = 64, height: int = 48) -> NDArray[np.uint8]:
    """A flat grey image; its level survives JPEG/MPEG-4 compression to within a few units."""
    return np.full((height, width, 3), level, np.uint8)


def write_video(path: Path, levels: list[int], fps: float = 25.0, fourcc: str = "MJPG") -> Path:
    """A small video whose n-th frame is `level_image(levels[n])`."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*fourcc), fps, (64, 48))
    assert writer.isOpened(), f"OpenCV cannot write {fourcc} to {path.suffix}"
    for level in levels:
        writer.write(level_image(level))
    writer.release()
    return path


def write_folder(folder: Path, levels: list[int], suffix: str = ".png") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, level in enumerate(levels):
        assert cv2.imwrite(str(folder / f"{i:04d}{suffix}"), level_image(level))
    return folder


def level_of(image: NDArray[np.uint8]) -> float:
    return float(image.mean())


def gst_rtsp_available() -> bool:
    if not Path(SYSTEM_PYTHON).exists():
        return False
    probe = (
        "import gi; gi.require_version('Gst', '1.0'); gi.require_version('GstRtspServer', '1.0');"
        "from gi.repository import Gst, GstRtspServer; Gst.init(None);"
        "assert all(Gst.ElementFactory.find(e) for e in "
        "('videotestsrc', 'jpegenc', 'rtpjpegpay', 'appsrc'))"
    )
    try:
        done = subprocess.run(
            [SYSTEM_PYTHON, "-c", probe], capture_output=True, timeout=30, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


class RtspServer:
    """sitl/rtsp_server.py as a subprocess on 127.0.0.1; `start` waits for its READY line."""

    def __init__(self, *args: str) -> None:
        self.args = list(args)
        self.proc: subprocess.Popen[bytes] | None = None
        self.url = ""
        self.port = 0

    def start(self, port: int = 0, stdin: int | None = None, timeout: float = 15.0) -> str:
        cmd = [SYSTEM_PYTHON, str(RTSP_SERVER), "--port", str(port), *self.args]
        self.proc = subprocess.Popen(
            cmd, stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL
        )
        assert self.proc.stdout is not None
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            if not sel.select(timeout):
                self.stop()
                pytest.fail(f"RTSP server gave no READY line in {timeout} s")
        line = self.proc.stdout.readline().decode().strip()
        if not line.startswith("READY "):
            self.stop()
            pytest.fail(f"RTSP server did not start: {line!r}")
        self.url = line.split()[1]
        self.port = int(self.url.rsplit(":", 1)[1].split("/", 1)[0])
        return self.url

    def kill(self) -> None:
        """SIGKILL: the camera vanishes without a goodbye (connections reset)."""
        if self.proc is not None:
            self.proc.kill()
            self._reap()

    def freeze(self) -> None:
        """SIGSTOP: connections stay open but nothing arrives (a hung camera)."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGSTOP)

    def thaw(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGCONT)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.terminate()
        self._reap()

    def _reap(self) -> None:
        if self.proc is None:
            return
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        for stream in (self.proc.stdout, self.proc.stdin):
            if stream is not None:
                stream.close()
        self.proc = None


@contextlib.contextmanager
def rtsp_server(*args: str) -> Iterator[RtspServer]:
    server = RtspServer(*args)
    try:
        yield server
    finally:
        server.stop()


def poll(predicate: Callable[[], object], timeout: float, interval: float = 0.02) -> float | None:
    """Seconds until ``predicate()`` held, or None if it did not within ``timeout``."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if predicate():
            return time.monotonic() - t0
        time.sleep(interval)
    return None
