"""V4L2 without a device: which OpenCV properties are set to what, in which order.

This is the one place a fake capture stands in for the real thing (CI has no camera); it
records every ``set`` and plays a driver that may pick another mode.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pytest
from camera_support import FakeClock
from hypothesis import given
from hypothesis import strategies as st
from structlog.testing import capture_logs

from sard.camera import CameraUnavailable, V4L2Source, make_source, open_source
from sard.camera.v4l2 import fourcc_code, fourcc_text, v4l2_properties
from sard.config.camera import CameraConfig


class FakeDriver:
    """A capture that accepts what it is told, except where ``overrides`` says otherwise."""

    def __init__(self, overrides: dict[int, float] | None = None, opened: bool = True) -> None:
        self.calls: list[tuple[int, float]] = []
        self.values: dict[int, float] = {}
        self.overrides = overrides or {}
        self.opened = opened
        self.released = False
        self.grabs = 0

    def isOpened(self) -> bool:  # noqa: N802  (OpenCV's name)
        return self.opened

    def set(self, prop: int, value: float) -> bool:
        self.calls.append((prop, value))
        self.values[prop] = self.overrides.get(prop, value)
        return True

    def get(self, prop: int) -> float:
        return self.values.get(prop, 0.0)

    def grab(self) -> bool:
        self.grabs += 1
        return self.grabs <= 2

    def retrieve(self) -> tuple[bool, Any]:
        width = int(self.values[cv2.CAP_PROP_FRAME_WIDTH])
        height = int(self.values[cv2.CAP_PROP_FRAME_HEIGHT])
        return True, np.zeros((height, width, 3), np.uint8)

    def read(self) -> tuple[bool, Any]:
        return self.retrieve() if self.grab() else (False, None)

    def release(self) -> None:
        self.released = True


def v4l2(driver: FakeDriver, **kw: Any) -> tuple[V4L2Source, list[tuple[str, int]]]:
    opened: list[tuple[str, int]] = []

    def opener(device: str) -> FakeDriver:
        opened.append((device, cv2.CAP_V4L2))
        return driver

    args = {"width": 1280, "height": 720, "fps": 30.0, "fourcc": "MJPG", **kw}
    source = V4L2Source(
        "/dev/video3", clock=FakeClock(), opener=opener, exists=lambda _p: True, **args
    )
    return source, opened


def test_properties_in_the_order_drivers_need() -> None:
    assert v4l2_properties(1920, 1080, 30.0, "MJPG") == [
        (cv2.CAP_PROP_FOURCC, float(cv2.VideoWriter.fourcc(*"MJPG"))),
        (cv2.CAP_PROP_FRAME_WIDTH, 1920.0),
        (cv2.CAP_PROP_FRAME_HEIGHT, 1080.0),
        (cv2.CAP_PROP_FPS, 30.0),
        (cv2.CAP_PROP_BUFFERSIZE, 1.0),
    ]


def test_open_sets_the_mode_and_reads_frames() -> None:
    driver = FakeDriver()
    source, opened = v4l2(driver, fourcc="YUYV", width=640, height=480, fps=60.0)
    with capture_logs() as logs:
        source.open()
    assert opened == [("/dev/video3", cv2.CAP_V4L2)]
    assert driver.calls == v4l2_properties(640, 480, 60.0, "YUYV")
    assert driver.calls[0] == (cv2.CAP_PROP_FOURCC, float(fourcc_code("YUYV")))
    assert [e["event"] for e in logs] == ["camera_mode"]
    assert logs[0]["fourcc"] == "YUYV" and logs[0]["fps"] == 60.0
    grabbed = source.read()
    assert grabbed is not None and grabbed.image.shape == (480, 640, 3)
    assert source.read() is not None
    with pytest.raises(CameraUnavailable, match="unplugged"):
        source.read()  # the driver stopped giving frames
    source.close()
    assert driver.released


def test_a_driver_that_picks_another_mode_is_logged() -> None:
    driver = FakeDriver(overrides={cv2.CAP_PROP_FRAME_WIDTH: 640, cv2.CAP_PROP_FRAME_HEIGHT: 480})
    source, _ = v4l2(driver)
    with capture_logs() as logs:
        source.open()
    assert [e["event"] for e in logs] == ["camera_mode_differs"]
    assert (logs[0]["width"], logs[0]["height"]) == (640, 480)
    source.close()


def test_a_device_that_will_not_open_is_unavailable() -> None:
    driver = FakeDriver(opened=False)
    source, _ = v4l2(driver)
    with pytest.raises(CameraUnavailable, match="cannot open"):
        source.open()
    assert driver.released and driver.calls == []


def test_config_reaches_the_source() -> None:
    cfg = CameraConfig(source="/dev/video5", width=800, height=600, fps=15, fourcc="YUYV")
    source = make_source(cfg)
    assert isinstance(source, V4L2Source)
    assert source.properties == v4l2_properties(800, 600, 15, "YUYV")


def test_absent_device_is_offline_and_retried() -> None:
    clock = FakeClock(block_after=1)
    with open_source(CameraConfig(source="/dev/video-sard-test-absent"), clock=clock) as reader:
        assert clock.blocked.wait(10)
        state = reader.state()
    assert not state.online and state.reason.endswith("no such device")
    assert state.kind == "v4l2" and state.restarts == 2


@given(st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), min_size=4, max_size=4))
def test_fourcc_round_trip(fourcc: str) -> None:
    assert fourcc_text(fourcc_code(fourcc)) == fourcc
    assert fourcc_code(fourcc) == cv2.VideoWriter.fourcc(*fourcc)


def test_fourcc_must_be_four_ascii_characters() -> None:
    with pytest.raises(ValueError, match="four ASCII"):
        fourcc_code("MJPEG")
