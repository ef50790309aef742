"""Camera sources: V4L2 devices, RTSP streams, video files and image folders.

The daemon calls `open_source` and then awaits `FrameReader.latest` (or iterates
`FrameReader.frames`); `FrameReader.state` feeds health and metrics; `FrameReader.aclose`
stops and joins the reader thread. See docs/camera.md.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable
from pathlib import Path

from sard.camera.announced import AnnouncedSource
from sard.camera.files import ImageFolderSource, VideoFileSource
from sard.camera.reader import CameraState, Frame, FrameReader, RestartPolicy
from sard.camera.rtsp import RtspSource
from sard.camera.source import (
    SYSTEM_CLOCK,
    CameraUnavailable,
    Clock,
    FrameSource,
    Grabbed,
    offline_after_s,
    redact,
)
from sard.camera.v4l2 import V4L2Source
from sard.config.camera import CameraConfig
from sard.errors import InputError

__all__ = [
    "SYSTEM_CLOCK",
    "AnnouncedSource",
    "CameraState",
    "CameraUnavailable",
    "Clock",
    "Frame",
    "FrameReader",
    "FrameSource",
    "Grabbed",
    "ImageFolderSource",
    "RestartPolicy",
    "RtspSource",
    "V4L2Source",
    "VideoFileSource",
    "make_source",
    "offline_after_s",
    "open_source",
    "opened",
]


def make_source(
    cfg: CameraConfig,
    clock: Clock = SYSTEM_CLOCK,
    announced: Callable[[], str | None] | None = None,
) -> FrameSource:
    """The source ``cfg.source`` names: ``rtsp://``/``rtsps://`` → RTSP, ``/dev/…`` → V4L2,
    ``mavlink`` → the RTSP stream the MAVLink camera announces (``announced`` gives its URI,
    `AnnouncedSource`), a folder → image folder, a file → video file.

    A missing device or an unreachable stream is not an error here (it may appear later: the
    reader keeps retrying); a missing file or folder, or an unknown scheme, is `InputError`.
    """
    src = cfg.source
    if src == "mavlink":
        return AnnouncedSource(cfg, announced or (lambda: None), clock)
    if src.lower().startswith(("rtsp://", "rtsps://")):
        return RtspSource(
            src,
            transport=cfg.rtsp_transport,
            open_timeout_s=cfg.open_timeout_s,
            read_timeout_s=offline_after_s(cfg.fps),
            clock=clock,
        )
    if src.startswith("/dev/"):
        return V4L2Source(
            src, width=cfg.width, height=cfg.height, fps=cfg.fps, fourcc=cfg.fourcc, clock=clock
        )
    if "://" in src:
        raise InputError(
            f"camera source {redact(src)}: unsupported scheme "
            "(use rtsp://…, /dev/videoN, a video file or an image folder)"
        )
    path = Path(src).expanduser()
    if path.is_dir():
        return ImageFolderSource(
            path, fps=cfg.fps, realtime=cfg.realtime, loop=cfg.loop, clock=clock
        )
    if path.is_file():
        return VideoFileSource(
            path, fallback_fps=cfg.fps, realtime=cfg.realtime, loop=cfg.loop, clock=clock
        )
    raise InputError(f"camera source {src}: no such file or folder")


def open_source(
    cfg: CameraConfig,
    *,
    clock: Clock = SYSTEM_CLOCK,
    announced: Callable[[], str | None] | None = None,
) -> FrameReader:
    """Build the source ``cfg.source`` names and start its reader thread.

    Raises `sard.errors.InputError` for a missing file/folder or an unsupported scheme; an
    unreachable stream or an absent device is not an error (the reader keeps retrying and
    `FrameReader.state` says why it is offline).
    """
    source = make_source(cfg, clock, announced)
    reader = FrameReader(
        source,
        fps=cfg.fps,
        retry_interval_s=cfg.retry_interval_s,
        retry_max_s=cfg.retry_max_s,
        clock=clock,
        expected_size=(cfg.width, cfg.height),
    )
    return reader.start()


@contextlib.asynccontextmanager
async def opened(factory: Callable[[], FrameReader]) -> AsyncIterator[FrameReader]:
    """``factory()``'s reader, opened off the event loop (a path checked, a device or stream
    opened, the reader thread started) and closed on exit: how async code opens a camera."""
    reader = await asyncio.to_thread(factory)
    async with reader:
        yield reader
