"""RTSP against a real server on loopback: GStreamer's gst-rtsp-server (sitl/rtsp_server.py).

The server runs under Debian's /usr/bin/python3 (python3-gi); the tests skip with the apt-get
line when it is not installed.
"""

from __future__ import annotations

import os
import struct
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from camera_support import GST_APT, SYSTEM_PYTHON, gst_rtsp_available, poll, rtsp_server

from sard.camera import RtspSource, open_source
from sard.camera.rtsp import (
    OPTIONS_ENV,
    capture_params,
    ffmpeg_capture_options,
    open_with_options,
)
from sard.camera.source import redact
from sard.config.camera import CameraConfig

RETRY_S = 1.0

needs_gst = pytest.mark.skipif(
    not gst_rtsp_available(),
    reason=f"needs Debian's GStreamer RTSP server for {SYSTEM_PYTHON}: {GST_APT}",
)


def test_low_delay_options_and_params() -> None:
    options = dict(kv.split(";") for kv in ffmpeg_capture_options().split("|"))
    assert options["rtsp_transport"] == "tcp"
    assert options["fflags"] == "nobuffer" and options["flags"] == "low_delay"
    assert (
        dict(kv.split(";") for kv in ffmpeg_capture_options("udp").split("|"))["rtsp_transport"]
        == "udp"
    )
    params = capture_params(5.0, 2.0)
    pairs = dict(zip(params[::2], params[1::2], strict=True))
    assert pairs == {
        cv2.CAP_PROP_OPEN_TIMEOUT_MSEC: 5000,
        cv2.CAP_PROP_READ_TIMEOUT_MSEC: 2000,
        cv2.CAP_PROP_N_THREADS: 1,
    }


def test_credentials_never_reach_logs() -> None:
    assert redact("rtsp://pilot:hunter2@127.0.0.1:8554/cam") == "rtsp://***@127.0.0.1:8554/cam"
    assert redact("rtsp://127.0.0.1/cam") == "rtsp://127.0.0.1/cam"
    source = RtspSource("rtsp://pilot:hunter2@127.0.0.1:1/cam")
    assert "hunter2" not in source.description


@needs_gst
def test_the_env_var_reaches_ffmpeg_and_is_restored() -> None:
    os.environ.pop(OPTIONS_ENV, None)
    with rtsp_server("--source", "testsrc", "--width", "160", "--height", "120") as server:
        url = server.start()
        params = capture_params(5, 5)
        bogus = open_with_options(url, "rtsp_transport;bogus", params)
        assert not bogus.isOpened()  # FFmpeg refused the option: it did read the variable
        bogus.release()
        good = open_with_options(url, ffmpeg_capture_options(), params)
        assert good.isOpened()
        good.release()
    assert OPTIONS_ENV not in os.environ


@needs_gst
async def test_stream_gives_frames_with_monotonic_capture_times() -> None:
    with rtsp_server(
        "--source", "testsrc", "--width", "320", "--height", "240", "--fps", "15"
    ) as s:
        url = s.start()
        before = time.monotonic()
        async with open_source(CameraConfig(source=url, fps=15)) as reader:
            seq = 0
            stamps = []
            for _ in range(5):
                frame = await reader.latest(seq, timeout=10)
                assert frame is not None
                assert frame.image.shape == (240, 320, 3)
                stamps.append(frame.t_capture)
                seq = frame.seq
            state = reader.state()
    assert before < stamps[0] < stamps[-1] <= time.monotonic()
    assert state.online and state.kind == "rtsp" and state.fps > 0 and state.restarts == 0


@needs_gst
@pytest.mark.parametrize("cut", ["kill", "freeze"])
def test_camera_cut_and_restored(cut: str) -> None:
    """Server killed (connection reset) or frozen (SIGSTOP: connected, silent) → offline within
    max(2/fps, 2 s); server back → frames again within retry_interval + 1 s."""
    cfg = CameraConfig(source="rtsp://placeholder", fps=15, retry_interval_s=RETRY_S)
    with rtsp_server("--source", "testsrc", "--width", "160", "--height", "120") as server:
        url = server.start()
        with open_source(cfg.model_copy(update={"source": url})) as reader:
            assert reader.wait_frame(0, 10) is not None and reader.state().online

            server.kill() if cut == "kill" else server.freeze()
            went_offline = poll(lambda: not reader.state().online, 10)
            assert went_offline is not None
            assert went_offline <= reader.offline_after_s + 0.5
            if cut == "freeze":  # nothing told us: only the silence did, at the threshold
                assert went_offline >= reader.offline_after_s - 0.2
            last = reader.wait_frame(0, 0)
            assert last is not None

            if cut == "kill":
                server.start(port=server.port)  # the camera comes back at the same address
            else:
                server.thaw()
            back = time.monotonic()
            resumed = reader.wait_frame(last.seq, RETRY_S + 1.0 + 5.0)
            assert resumed is not None, f"no frame after restore: {reader.state()}"
            # the spec's bound, plus 1 s of slack for a loaded 2-core CI machine
            assert resumed.t_capture - back <= RETRY_S + 1.0 + 1.0
            state = reader.state()
            assert state.online and state.restarts >= 1


def jpeg(bgr: tuple[int, int, int]) -> bytes:
    image = np.zeros((120, 160, 3), np.uint8)
    image[:] = bgr
    ok, data = cv2.imencode(".jpg", image)
    assert ok
    return bytes(data.tobytes())


@needs_gst
def test_folder_feed_is_served(tmp_path: Path) -> None:
    (tmp_path / "0.jpg").write_bytes(jpeg((0, 0, 255)))
    with rtsp_server("--source", f"folder:{tmp_path}", "--fps", "10") as server:
        url = server.start()
        with open_source(CameraConfig(source=url, fps=10)) as reader:
            frame = reader.wait_frame(0, 10)
            assert frame is not None and frame.image.shape == (120, 160, 3)
            b, g, r = (float(c) for c in frame.image.reshape(-1, 3).mean(axis=0))
            assert r > 200 and b < 50 and g < 50


@needs_gst
def test_pipe_feed_serves_the_newest_frame() -> None:
    """The renderer's path: length-prefixed JPEGs on the server's stdin."""
    with rtsp_server("--source", "pipe:-", "--fps", "10") as server:
        url = server.start(stdin=subprocess.PIPE)
        assert server.proc is not None and server.proc.stdin is not None
        pipe = server.proc.stdin

        def send(bgr: tuple[int, int, int]) -> None:
            data = jpeg(bgr)
            pipe.write(struct.pack(">I", len(data)) + data)
            pipe.flush()

        send((255, 0, 0))
        with open_source(CameraConfig(source=url, fps=10)) as reader:
            frame = reader.wait_frame(0, 10)
            assert frame is not None and frame.image[..., 0].mean() > 200  # blue
            send((0, 255, 0))

            def green() -> bool:
                got = reader.wait_frame(0, 0.5)
                return got is not None and float(got.image[..., 1].mean()) > 200

            assert poll(green, 10) is not None
