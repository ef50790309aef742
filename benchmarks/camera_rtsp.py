"""RTSP camera numbers against the real GStreamer server on loopback (docs/camera.md).

    nice -n 10 .venv/bin/python benchmarks/camera_rtsp.py [--runs 5] [--changes 20]

1. open + first frame with sard's low-delay FFmpeg options vs FFmpeg's defaults (TCP both),
   interleaved run by run in one process;
2. latency from writing a JPEG into the server's ``pipe:-`` feed until sard's reader hands out
   a frame showing it (includes up to one server tick, 1/fps).

Needs /usr/bin/python3 with python3-gi and gir1.2-gst-rtsp-server-1.0 (see docs/camera.md).
"""

from __future__ import annotations

import argparse
import statistics
import struct
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np

from sard.camera import open_source
from sard.camera.rtsp import capture_params, ffmpeg_capture_options, open_with_options
from sard.config.camera import CameraConfig

SERVER = Path(__file__).resolve().parents[1] / "sitl" / "rtsp_server.py"


def start(*args: str) -> tuple[subprocess.Popen[bytes], str]:
    proc = subprocess.Popen(
        ["/usr/bin/python3", str(SERVER), "--port", "0", *args],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline().decode().split()
    if not line or line[0] != "READY":
        raise SystemExit("rtsp_server.py did not start (is gst-rtsp-server installed?)")
    return proc, line[1]


def stop(proc: subprocess.Popen[bytes]) -> None:
    proc.terminate()
    proc.wait(10)
    for stream in (proc.stdin, proc.stdout):
        if stream is not None:
            stream.close()


def open_times(runs: int) -> None:
    proc, url = start("--source", "testsrc", "--width", "640", "--height", "480", "--fps", "30")
    variants = {"ffmpeg defaults": "rtsp_transport;tcp", "sard low-delay": ffmpeg_capture_options()}
    times: dict[str, list[float]] = {name: [] for name in variants}
    try:
        for _ in range(runs):
            for name, options in variants.items():
                t0 = time.monotonic()
                cap = open_with_options(url, options, capture_params(5, 5))
                ok, _ = cap.read()
                times[name].append(time.monotonic() - t0)
                cap.release()
                assert ok, f"{name}: no frame"
    finally:
        stop(proc)
    base = statistics.median(times["ffmpeg defaults"])
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"open+first frame 640x480@30, {name:16s}: median {med * 1000:5.0f} ms "
              f"(n={runs}), ratio {med / base:.2f}")  # fmt: skip


def feed_latency(changes: int, fps: int = 30) -> None:
    proc, url = start("--source", "pipe:-", "--fps", str(fps))
    assert proc.stdin is not None
    pipe = proc.stdin

    def send(level: int) -> None:
        ok, data = cv2.imencode(".jpg", np.full((480, 640, 3), level, np.uint8))
        assert ok
        pipe.write(struct.pack(">I", len(data)) + data.tobytes())
        pipe.flush()

    lat: list[float] = []
    try:
        send(0)
        with open_source(CameraConfig(source=url, fps=fps)) as reader:
            frame = reader.wait_frame(0, 10)
            assert frame is not None
            seq = frame.seq
            for i in range(changes):
                level = 40 + (i % 2) * 160
                t0 = time.monotonic()
                send(level)
                while True:
                    got = reader.wait_frame(seq, 5)
                    assert got is not None, "stream stalled"
                    seq = got.seq
                    if abs(float(got.image.mean()) - level) < 10:
                        break
                lat.append(got.t_capture - t0)
                time.sleep(0.1)
            fps_measured = reader.state().fps
    finally:
        stop(proc)
    med_ms, max_ms = statistics.median(lat) * 1000, max(lat) * 1000
    print(f"pipe -> RTSP -> reader latency at {fps} fps: median {med_ms:.0f} ms, "
          f"max {max_ms:.0f} ms (n={changes}); reader fps {fps_measured:.1f}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--changes", type=int, default=20)
    args = ap.parse_args()
    open_times(args.runs)
    feed_latency(args.changes)


if __name__ == "__main__":
    main()
