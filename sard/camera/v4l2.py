"""A V4L2 camera (``/dev/videoN`` or a stable ``/dev/v4l/by-id/…`` link) through OpenCV.

The mode is requested in the order drivers want it: the pixel format (FOURCC) first — many
UVC cameras offer high resolutions only as MJPG — then the size, then the frame rate, and a
one-frame driver buffer so ``grab()`` returns the newest frame, not one queued seconds ago.
The driver may pick something else; what it actually gave is read back and logged.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import structlog

from sard.camera.source import SYSTEM_CLOCK, CameraUnavailable, Capture, Clock, Grabbed

log = structlog.get_logger(__name__)

DRIVER_BUFFERS = 1


def fourcc_code(fourcc: str) -> int:
    """``"MJPG"`` → the little-endian 32-bit code V4L2 and OpenCV use."""
    if len(fourcc) != 4 or not fourcc.isascii():
        raise ValueError(f"fourcc must be four ASCII characters, not {fourcc!r}")
    a, b, c, d = (ord(ch) for ch in fourcc)
    return a | (b << 8) | (c << 16) | (d << 24)


def fourcc_text(code: float) -> str:
    """The inverse of `fourcc_code` (for logging what the driver chose)."""
    n = int(code)
    return "".join(chr((n >> shift) & 0xFF) for shift in (0, 8, 16, 24))


def v4l2_properties(width: int, height: int, fps: float, fourcc: str) -> list[tuple[int, float]]:
    """The ``(cv2.CAP_PROP_*, value)`` pairs set on the capture, in the order they are set."""
    return [
        (cv2.CAP_PROP_FOURCC, float(fourcc_code(fourcc))),
        (cv2.CAP_PROP_FRAME_WIDTH, float(width)),
        (cv2.CAP_PROP_FRAME_HEIGHT, float(height)),
        (cv2.CAP_PROP_FPS, float(fps)),
        (cv2.CAP_PROP_BUFFERSIZE, float(DRIVER_BUFFERS)),
    ]


def _open_v4l2(device: str) -> Capture:
    cap: Capture = cv2.VideoCapture(device, cv2.CAP_V4L2)
    return cap


class V4L2Source:
    """A local camera device; a missing device (unplugged) is a lost source, retried."""

    kind: str = "v4l2"

    def __init__(
        self,
        device: str,
        *,
        width: int,
        height: int,
        fps: float,
        fourcc: str,
        clock: Clock = SYSTEM_CLOCK,
        opener: Callable[[str], Capture] = _open_v4l2,
        exists: Callable[[str], bool] = lambda p: Path(p).exists(),
    ) -> None:
        self.device = device
        self.properties = v4l2_properties(width, height, fps, fourcc)
        self._clock = clock
        self._opener = opener
        self._exists = exists
        self._cap: Capture | None = None

    @property
    def description(self) -> str:
        return self.device

    @property
    def pace_hz(self) -> float | None:
        return None  # the sensor paces itself

    def open(self) -> None:
        self.close()
        if not self._exists(self.device):
            raise CameraUnavailable(f"{self.device}: no such device")
        try:
            cap = self._opener(self.device)
        except cv2.error as err:
            raise CameraUnavailable(f"{self.device}: cannot open: {err}") from err
        if not cap.isOpened():
            cap.release()
            raise CameraUnavailable(f"{self.device}: cannot open (busy, or not a capture device)")
        refused = [prop for prop, value in self.properties if not cap.set(prop, value)]
        got = {
            "fourcc": fourcc_text(cap.get(cv2.CAP_PROP_FOURCC)),
            "width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            "fps": float(cap.get(cv2.CAP_PROP_FPS)),
        }
        want = dict(self.properties)
        if refused or (got["width"], got["height"]) != (
            int(want[cv2.CAP_PROP_FRAME_WIDTH]),
            int(want[cv2.CAP_PROP_FRAME_HEIGHT]),
        ):
            log.warning("camera_mode_differs", device=self.device, refused=refused, **got)
        else:
            log.info("camera_mode", device=self.device, **got)
        self._cap = cap

    def read(self) -> Grabbed | None:
        if self._cap is None:
            raise CameraUnavailable(f"{self.device}: not open")
        try:
            if not self._cap.grab():
                raise CameraUnavailable(f"{self.device}: no frame (unplugged?)")
            t_capture = self._clock.monotonic()
            ok, image = self._cap.retrieve()
        except cv2.error as err:
            raise CameraUnavailable(f"{self.device}: capture failed: {err}") from err
        if not ok or image is None:
            raise CameraUnavailable(f"{self.device}: frame could not be decoded")
        return Grabbed(image, t_capture)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
