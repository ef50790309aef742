"""Recorded footage as a camera: a video file or a folder of images.

Both can be paced in real time (the reader waits between frames; a file at its own frame rate,
a folder at the configured ``fps``) or read as fast as they decode (benchmarks, batch replays),
and both can loop. Looping re-opens the file / lists the folder again, so a file or folder that
vanished is noticed at the next pass and handled like a lost camera (offline, reconnect).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import cast

import cv2
import structlog

from sard.camera.source import SYSTEM_CLOCK, CameraUnavailable, Capture, Clock, Grabbed, Image

log = structlog.get_logger(__name__)

IMAGE_SUFFIXES = frozenset({".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"})
MAX_FILE_FPS = 1000.0


def _open_video(path: str) -> Capture:
    cap: Capture = cv2.VideoCapture(path)
    return cap


class VideoFileSource:
    """A video file OpenCV can decode (FFmpeg backend: mp4/mkv/avi with H.264, MPEG-4, MJPEG…)."""

    kind: str = "file"

    def __init__(
        self,
        path: Path,
        *,
        fallback_fps: float,
        realtime: bool = True,
        loop: bool = False,
        clock: Clock = SYSTEM_CLOCK,
        opener: Callable[[str], Capture] = _open_video,
    ) -> None:
        self.path = path
        self.fallback_fps = fallback_fps
        self.realtime = realtime
        self.loop = loop
        self._clock = clock
        self._opener = opener
        self._cap: Capture | None = None
        self._file_fps: float | None = None

    @property
    def description(self) -> str:
        return str(self.path)

    @property
    def pace_hz(self) -> float | None:
        if not self.realtime:
            return None
        return self._file_fps or self.fallback_fps

    def open(self) -> None:
        self.close()
        if not self.path.is_file():
            raise CameraUnavailable(f"{self.path}: no such file")
        cap = self._opener(str(self.path))
        if not cap.isOpened():
            cap.release()
            raise CameraUnavailable(f"{self.path}: cannot decode this video")
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        self._file_fps = fps if 0 < fps <= MAX_FILE_FPS else None
        self._cap = cap

    def read(self) -> Grabbed | None:
        got = self._next()
        if got is not None or not self.loop:
            return got
        self.open()  # start over; raises CameraUnavailable if the file went away
        got = self._next()
        if got is None:
            raise CameraUnavailable(f"{self.path}: no frame after starting over")
        return got

    def _next(self) -> Grabbed | None:
        if self._cap is None:
            raise CameraUnavailable(f"{self.path}: not open")
        try:
            ok, image = self._cap.read()
        except cv2.error as err:
            raise CameraUnavailable(f"{self.path}: decode failed: {err}") from err
        if not ok or image is None:
            return None
        return Grabbed(image, self._clock.monotonic())

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class ImageFolderSource:
    """The images of a folder in name order (``.jpg .jpeg .png .bmp .tif .tiff .webp``).

    Unreadable files are skipped with a warning; a pass with no readable image at all, or a
    folder that vanished, is a lost source.
    """

    kind: str = "folder"

    def __init__(
        self,
        folder: Path,
        *,
        fps: float,
        realtime: bool = True,
        loop: bool = False,
        clock: Clock = SYSTEM_CLOCK,
    ) -> None:
        self.folder = folder
        self.fps = fps
        self.realtime = realtime
        self.loop = loop
        self._clock = clock
        self._files: list[Path] = []
        self._index = 0
        self._read_this_pass = 0
        self.skipped = 0

    @property
    def description(self) -> str:
        return str(self.folder)

    @property
    def pace_hz(self) -> float | None:
        return self.fps if self.realtime else None

    def open(self) -> None:
        self._list()

    def _list(self) -> None:
        try:
            files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        except OSError as err:
            raise CameraUnavailable(f"{self.folder}: cannot list folder: {err.strerror}") from err
        if not files:
            raise CameraUnavailable(f"{self.folder}: no images")
        self._files = files
        self._index = 0
        self._read_this_pass = 0

    def read(self) -> Grabbed | None:
        while True:
            if self._index >= len(self._files):
                if self._read_this_pass == 0:
                    raise CameraUnavailable(f"{self.folder}: no readable image")
                if not self.loop:
                    return None
                self._list()
            path = self._files[self._index]
            self._index += 1
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                self.skipped += 1
                log.warning("camera_image_unreadable", path=str(path))
                continue
            self._read_this_pass += 1
            return Grabbed(cast(Image, image), self._clock.monotonic())

    def close(self) -> None:
        self._files = []
        self._index = 0
