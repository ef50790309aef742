#!/usr/bin/python3
"""A real RTSP server on loopback for tests and the demo: GStreamer's gst-rtsp-server.

Run it with Debian's ``/usr/bin/python3`` (it needs ``python3-gi`` and
``gir1.2-gst-rtsp-server-1.0``, not the project's venv)::

    /usr/bin/python3 sitl/rtsp_server.py --port 0 --path /cam --source testsrc
    /usr/bin/python3 sitl/rtsp_server.py --source folder:frames/ --fps 10
    /usr/bin/python3 sitl/rtsp_server.py --source pipe:/tmp/frames.fifo   # or pipe:- for stdin

When it listens it prints one line ``READY rtsp://127.0.0.1:PORT/PATH`` on stdout (with the
port actually bound when ``--port 0``), then serves until SIGTERM/SIGINT.

The stream is Motion-JPEG over RTP (RFC 2435, payload type 26): it needs only the
``base`` and ``good`` plugin sets, and FFmpeg (OpenCV's backend) decodes it. RFC 2435 carries
4:2:0/4:2:2 JPEGs with their size in the stream, so every source is (re-)encoded here as 4:2:0
JPEG; fed frames may be any baseline JPEG, and their size may change from frame to frame.
Sources:

``testsrc``
    GStreamer's moving-ball test pattern at ``--width``×``--height``, ``--fps``.
``folder:DIR``
    The ``*.jpg``/``*.jpeg`` files of DIR in name order, one per frame at ``--fps``, over and
    over; the folder is listed again at each pass, so a renderer may keep adding frames.
``pipe:PATH``
    Length-prefixed JPEG frames (4-byte big-endian length, then the JPEG bytes) read from a FIFO
    or file (``-`` = stdin); the latest received frame is sent at ``--fps``, like a camera that
    keeps repeating its sensor's newest image. This is how a scene renderer feeds it.
``file:PATH``
    A video file decoded by GStreamer (``decodebin``) and re-encoded as JPEG; which containers
    and codecs work depends on the plugins installed (AVI/MJPEG needs only ``good``). It
    plays once per client connection; at its end the stream ends (the client reconnects).

Serves only on 127.0.0.1 (``--host`` may name another loopback address).
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import signal
import struct
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402  (after require_version)

JPEG_SUFFIXES = {".jpg", ".jpeg"}
MAX_FRAME_BYTES = 64 * 1024 * 1024


class FolderFeed:
    """Cycles through the JPEG files of a folder, listing it again at each pass."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._queue: list[Path] = []

    def next_jpeg(self) -> bytes | None:
        for _ in range(2):
            if not self._queue:
                try:
                    self._queue = sorted(
                        p for p in self.folder.iterdir() if p.suffix.lower() in JPEG_SUFFIXES
                    )
                except OSError:
                    return None
            while self._queue:
                path = self._queue.pop(0)
                try:
                    return path.read_bytes()
                except OSError:
                    continue
        return None


class PipeFeed:
    """Reads length-prefixed JPEG frames from a pipe in a thread; hands out the newest one."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._latest: bytes | None = None
        self._lock = threading.Lock()
        threading.Thread(target=self._read, name="rtsp-pipe-reader", daemon=True).start()

    def _read(self) -> None:
        stream = sys.stdin.buffer if self.path == "-" else open(self.path, "rb")  # noqa: SIM115
        with stream:
            while True:
                head = stream.read(4)
                if len(head) < 4:
                    return
                (size,) = struct.unpack(">I", head)
                if size == 0 or size > MAX_FRAME_BYTES:
                    sys.stderr.write(f"rtsp_server: bad frame length {size}, pipe closed\n")
                    return
                data = stream.read(size)
                if len(data) < size:
                    return
                with self._lock:
                    self._latest = data

    def next_jpeg(self) -> bytes | None:
        with self._lock:
            return self._latest


Feed = FolderFeed | PipeFeed


class AppsrcFactory(GstRtspServer.RTSPMediaFactory):  # type: ignore[misc]
    """A media factory whose pipeline starts at an ``appsrc`` we push JPEG frames into."""

    def __init__(self, feed: Feed, fps: int) -> None:
        super().__init__()
        self.feed = feed
        self.fps = fps
        self.set_launch(
            f"( appsrc name=src is-live=true format=time do-timestamp=true "
            f"caps=image/jpeg,framerate={fps}/1 ! jpegdec ! videoconvert ! "
            "video/x-raw,format=I420 ! jpegenc quality=85 ! rtpjpegpay name=pay0 pt=26 )"
        )
        self.connect("media-configure", self._configure)

    def _configure(self, _factory: Any, media: Any) -> None:
        appsrc = media.get_element().get_child_by_name("src")
        state = {"running": True}

        def push() -> bool:
            if not state["running"]:
                return False
            data = self.feed.next_jpeg()
            if data is not None:
                buf = Gst.Buffer.new_wrapped(data)
                buf.duration = Gst.SECOND // self.fps
                if appsrc.emit("push-buffer", buf) != Gst.FlowReturn.OK:
                    state["running"] = False
                    return False
            return True

        def stop(*_: Any) -> None:
            state["running"] = False

        media.connect("unprepared", stop)
        GLib.timeout_add(max(1, 1000 // self.fps), push)


def launch_line(source: str, width: int, height: int, fps: int) -> str | None:
    """The gst-launch pipeline for the sources that need no appsrc (None for those that do)."""
    caps = f"video/x-raw,format=I420,width={width},height={height},framerate={fps}/1"
    if source == "testsrc":
        return (
            f"( videotestsrc is-live=true pattern=ball ! {caps} ! "
            "jpegenc quality=85 ! rtpjpegpay name=pay0 pt=26 )"
        )
    if source.startswith("file:"):
        path = source[len("file:") :].replace('"', '\\"')
        return (
            f'( filesrc location="{path}" ! decodebin ! videoconvert ! videoscale ! '
            f"videorate ! {caps} ! jpegenc quality=85 ! rtpjpegpay name=pay0 pt=26 )"
        )
    return None


def make_factory(source: str, width: int, height: int, fps: int) -> Any:
    line = launch_line(source, width, height, fps)
    if line is not None:
        factory = GstRtspServer.RTSPMediaFactory()
        factory.set_launch(line)
        return factory
    feed: Feed
    if source.startswith("folder:"):
        folder = Path(source[len("folder:") :])
        if not folder.is_dir():
            raise SystemExit(f"rtsp_server: {folder}: not a folder")
        feed = FolderFeed(folder)
    elif source.startswith("pipe:"):
        feed = PipeFeed(source[len("pipe:") :])
    else:
        raise SystemExit(f"rtsp_server: unknown source {source!r} (testsrc, folder:, pipe:, file:)")
    return AppsrcFactory(feed, fps)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--host", default="127.0.0.1", help="loopback address to listen on")
    ap.add_argument("--port", type=int, default=8554, help="TCP port; 0 = any free port")
    ap.add_argument("--path", default="/cam", help="mount point, e.g. /cam")
    ap.add_argument(
        "--source", default="testsrc", help="testsrc | folder:DIR | pipe:PATH | file:PATH"
    )
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--fps", type=int, default=15)
    args = ap.parse_args(argv)
    if not ipaddress.ip_address(args.host).is_loopback:
        raise SystemExit("rtsp_server: serves on loopback addresses only")
    if not 1 <= args.fps <= 240 or not args.path.startswith("/"):
        raise SystemExit("rtsp_server: --fps must be 1..240 and --path must start with /")

    Gst.init(None)
    server = GstRtspServer.RTSPServer()
    server.set_address(args.host)
    server.set_service(str(args.port))
    factory = make_factory(args.source, args.width, args.height, args.fps)
    factory.set_shared(True)
    server.get_mount_points().add_factory(args.path, factory)
    if server.attach(None) == 0:
        raise SystemExit(f"rtsp_server: cannot listen on {args.host}:{args.port}")

    loop = GLib.MainLoop()
    quit_: Callable[[], bool] = lambda: (loop.quit(), False)[1]  # noqa: E731
    for sig in (signal.SIGTERM, signal.SIGINT):
        GLib.unix_signal_add(GLib.PRIORITY_DEFAULT, sig, quit_)
    sys.stdout.write(f"READY rtsp://{args.host}:{server.get_bound_port()}{args.path}\n")
    sys.stdout.flush()
    loop.run()
    return 0


if __name__ == "__main__":
    os.environ.setdefault("GST_DEBUG", "1")
    sys.exit(main())
