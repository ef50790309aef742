"""`AnnouncedSource`: ``camera.source = "mavlink"``, the stream the MAVLink camera announces.

The URI comes from the camera's VIDEO_STREAM_INFORMATION (`sard.telemetry.camera_proto`), read
by the telemetry hub; ``announced`` is how this source asks for it (from the reader thread: a
plain attribute read). Until one is announced, `open` fails with the reason and the reader
retries with its backoff (`RestartPolicy`), so the camera check of health says what is missing;
once a URI is known it is opened as an RTSP stream. A camera that announces a different URI
later (another stream, a new address) makes `read` fail once: the reader reopens on the new one.
"""

from __future__ import annotations

from collections.abc import Callable

from sard.camera.rtsp import RtspSource
from sard.camera.source import CameraUnavailable, Clock, Grabbed, offline_after_s, redact
from sard.config.camera import CameraConfig

NOT_ANNOUNCED = (
    'camera.source = "mavlink": no stream announced yet (no VIDEO_STREAM_INFORMATION with an '
    "rtsp:// URI from a MAVLink camera; is the camera on the autopilot's link?)"
)


class AnnouncedSource:
    """An RTSP source whose URI the MAVLink camera announces; see the module."""

    kind = "mavlink"

    def __init__(
        self, cfg: CameraConfig, announced: Callable[[], str | None], clock: Clock
    ) -> None:
        self._cfg = cfg
        self._announced = announced
        self._clock = clock
        self._inner: RtspSource | None = None
        self._uri: str | None = None

    @property
    def description(self) -> str:
        uri = self._uri or self._announced()
        return f"mavlink ({redact(uri)})" if uri else "mavlink (no stream announced yet)"

    @property
    def pace_hz(self) -> float | None:
        return None

    def open(self) -> None:
        uri = self._announced()
        if not uri:
            raise CameraUnavailable(NOT_ANNOUNCED)
        self._uri = uri
        self._inner = RtspSource(
            uri,
            transport=self._cfg.rtsp_transport,
            open_timeout_s=self._cfg.open_timeout_s,
            read_timeout_s=offline_after_s(self._cfg.fps),
            clock=self._clock,
        )
        self._inner.open()

    def read(self) -> Grabbed | None:
        if self._inner is None:
            raise CameraUnavailable(NOT_ANNOUNCED)
        uri = self._announced()
        if uri and uri != self._uri:
            raise CameraUnavailable(f"the camera announced another stream: {redact(uri)}")
        return self._inner.read()

    def close(self) -> None:
        if self._inner is not None:
            self._inner.close()
            self._inner = None
