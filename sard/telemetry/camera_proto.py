"""The MAVLink camera protocol as sard reads it: what a camera announces about its geometry.

Pure, no I/O. A gimbal camera on MAVLink (Siyi, Gremsy/Payload SDK, the PX4 and ArduPilot camera
managers) sends, on request or streamed:

- CAMERA_INFORMATION: focal length (mm), sensor size (mm), resolution — the lens at its widest;
- CAMERA_SETTINGS: ``zoomLevel``, a *percentage of the lens's range*, not a magnification, so
  sard cannot turn it into a field of view: a change only makes the link ask for
  CAMERA_FOV_STATUS at once (`sard.telemetry.camera_link`);
- CAMERA_FOV_STATUS: the field of view now (deg) and the image centre's lat/lon: what the
  zoom does to the geometry, stamped with the camera's ``time_boot_ms``;
- VIDEO_STREAM_INFORMATION: the stream's URI, resolution and field of view.

`CameraGeometry` keeps these per camera component (the first one heard is locked in, as the
gimbal is) and answers `fov_at` (the announced FOV at a frame's time: a step series, the newest
announcement at or before ``t``) and `zoom_at` (that FOV as the focal-length factor
`FrameProcessor.at_size` applies to the configured intrinsics). Parsers return ``None`` for a
message without usable fields; every value is bounded (a FOV in (0, 180), a URI of at most 160
printable characters) before it is believed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from sard.telemetry.buffer import Series
from sard.telemetry.raw import Raw, Source

CAMERA_MESSAGES = (
    "CAMERA_INFORMATION",
    "CAMERA_SETTINGS",
    "CAMERA_FOV_STATUS",
    "VIDEO_STREAM_INFORMATION",
)
MESSAGE_IDS = {
    "CAMERA_INFORMATION": 259,
    "CAMERA_SETTINGS": 260,
    "VIDEO_STREAM_INFORMATION": 269,
    "CAMERA_FOV_STATUS": 271,
}
MAV_COMP_ID_CAMERA = 100
"""MAVLink's first camera component id (CAMERA2…6 are 101…105)."""
INT32_MAX = 2**31 - 1
"""CAMERA_FOV_STATUS's "unknown" for lat/lon_image (the centre above the horizon)."""
MAX_URI = 160
"""VIDEO_STREAM_INFORMATION.uri is char[160]."""
URI_SCHEMES = ("rtsp://", "rtsps://")
"""What `camera.source = "mavlink"` can open (`sard.camera.rtsp`)."""


@dataclass(frozen=True, slots=True)
class CameraInfo:
    """CAMERA_INFORMATION: the lens and sensor (mm, NaN where unknown) and the resolution."""

    vendor: str
    model: str
    focal_mm: float
    sensor_h_mm: float
    sensor_v_mm: float
    width: int
    height: int

    @property
    def hfov_deg(self) -> float | None:
        """``2·atan(sensor/(2f))``; None without both sizes."""
        return _fov(self.sensor_h_mm, self.focal_mm)

    @property
    def vfov_deg(self) -> float | None:
        return _fov(self.sensor_v_mm, self.focal_mm)


@dataclass(frozen=True, slots=True)
class Fov:
    """CAMERA_FOV_STATUS: the field of view now, and where the image centre is on the ground
    (None: unknown, e.g. above the horizon)."""

    hfov_deg: float
    vfov_deg: float | None
    centre: tuple[float, float] | None


@dataclass(frozen=True, slots=True)
class VideoStream:
    """VIDEO_STREAM_INFORMATION: a stream the camera offers."""

    stream_id: int
    uri: str
    """Empty when the camera named no usable (``rtsp://``) URI."""
    width: int
    height: int
    hfov_deg: float | None
    name: str


def _fov(size_mm: float, focal_mm: float) -> float | None:
    if not (math.isfinite(size_mm) and math.isfinite(focal_mm)) or size_mm <= 0 or focal_mm <= 0:
        return None
    return math.degrees(2 * math.atan(size_mm / (2 * focal_mm)))


def _number(fields: dict[str, Any], name: str) -> float:
    v = fields.get(name)
    if isinstance(v, bool) or not isinstance(v, int | float):
        return math.nan
    return float(v)


def _count(fields: dict[str, Any], name: str) -> int:
    v = _number(fields, name)
    return int(v) if math.isfinite(v) and 0 <= v <= 65535 else 0


def _angle(v: float) -> float | None:
    return v if math.isfinite(v) and 0 < v < 180 else None


def _text(value: Any, limit: int) -> str | None:
    """A MAVLink char/uint8 array as text (MavlinkDirect gives a string or a list of bytes),
    cut at the first NUL; None when it is not printable ASCII or longer than ``limit``."""
    if isinstance(value, list):
        if not all(isinstance(b, int) and not isinstance(b, bool) and 0 <= b < 256 for b in value):
            return None
        value = bytes(value).decode("latin-1")
    if not isinstance(value, str):
        return None
    text: str = value.split("\0", 1)[0]
    if len(text) > limit or not all(" " <= ch <= "~" for ch in text):
        return None
    return text


def camera_information(raw: Raw) -> CameraInfo | None:
    f = raw.fields
    if "focal_length" not in f and "resolution_h" not in f:
        return None
    return CameraInfo(
        vendor=_text(f.get("vendor_name", ""), 32) or "",
        model=_text(f.get("model_name", ""), 32) or "",
        focal_mm=_number(f, "focal_length"),
        sensor_h_mm=_number(f, "sensor_size_h"),
        sensor_v_mm=_number(f, "sensor_size_v"),
        width=_count(f, "resolution_h"),
        height=_count(f, "resolution_v"),
    )


def camera_settings(raw: Raw) -> float | None:
    """CAMERA_SETTINGS' ``zoomLevel`` (0–100 % of the range); None where unknown."""
    zoom = _number(raw.fields, "zoomLevel")
    return zoom if math.isfinite(zoom) and 0 <= zoom <= 100 else None


def camera_fov_status(raw: Raw) -> Fov | None:
    f = raw.fields
    hfov = _angle(_number(f, "hfov"))
    if hfov is None:
        return None
    lat, lon = _number(f, "lat_image"), _number(f, "lon_image")
    centre = None
    if math.isfinite(lat) and math.isfinite(lon) and INT32_MAX not in (lat, lon):
        lat_deg, lon_deg = lat * 1e-7, lon * 1e-7
        if abs(lat_deg) <= 90 and abs(lon_deg) <= 180:
            centre = (lat_deg, lon_deg)
    return Fov(hfov, _angle(_number(f, "vfov")), centre)


def video_stream_information(raw: Raw) -> VideoStream | None:
    f = raw.fields
    uri = _text(f.get("uri", ""), MAX_URI)
    if uri is None:
        return None
    if not uri.lower().startswith(URI_SCHEMES):
        uri = ""
    return VideoStream(
        stream_id=_count(f, "stream_id"),
        uri=uri,
        width=_count(f, "resolution_h"),
        height=_count(f, "resolution_v"),
        hfov_deg=_angle(_number(f, "hfov")),
        name=_text(f.get("name", ""), 32) or "",
    )


def zoom_factor(base_hfov_deg: float, hfov_deg: float) -> float:
    """The focal-length factor that turns a camera of ``base_hfov_deg`` into one of
    ``hfov_deg`` at the same image width: ``tan(base/2) / tan(hfov/2)``."""
    return math.tan(math.radians(base_hfov_deg) / 2) / math.tan(math.radians(hfov_deg) / 2)


def zoomed_hfov_deg(base_hfov_deg: float, zoom: float) -> float:
    """The hfov of a camera of ``base_hfov_deg`` with its focal length × ``zoom``."""
    return math.degrees(2 * math.atan(math.tan(math.radians(base_hfov_deg) / 2) / zoom))


class CameraGeometry:
    """What one camera component announced, and its field of view over time (see the module).

    ``component`` is the camera's (system, component), or None until the first camera message
    is heard (then locked in; messages of other components are counted in `ignored`).
    """

    def __init__(self, horizon_s: float, component: Source | None = None) -> None:
        self.component = component
        self.info: CameraInfo | None = None
        self.stream: VideoStream | None = None
        self.zoom_level: float | None = None
        self.centre: tuple[float, tuple[float, float]] | None = None
        """The newest known image centre on the ground (lat, lon) and when it came."""
        self.fov = Series[tuple[float, float | None]]("camera_fov", horizon_s)
        self.ignored = 0
        self.rejected = 0

    @property
    def announced(self) -> bool:
        return self.info is not None or self.stream is not None or self.fov.count > 0

    @property
    def stream_uri(self) -> str | None:
        """The RTSP URI the camera announced (`camera.source = "mavlink"`); None: none yet."""
        return self.stream.uri if self.stream is not None and self.stream.uri else None

    def wide_hfov_deg(self) -> float | None:
        """The camera's own hfov at its widest: the stream's, else CAMERA_INFORMATION's."""
        if self.stream is not None and self.stream.hfov_deg is not None:
            return self.stream.hfov_deg
        return None if self.info is None else self.info.hfov_deg

    def resolution(self) -> tuple[int, int] | None:
        """The announced frame size: the stream's, else CAMERA_INFORMATION's (0: unknown)."""
        for w, h in (
            (0, 0) if self.stream is None else (self.stream.width, self.stream.height),
            (0, 0) if self.info is None else (self.info.width, self.info.height),
        ):
            if w > 0 and h > 0:
                return w, h
        return None

    def take(self, raw: Raw, t: float) -> str | None:
        """File one camera message stamped ``t``; returns what changed (``"zoom"`` for a new
        zoom level, the message's name otherwise) or None (ignored or unusable)."""
        if self.component is None:
            self.component = raw.source
        if raw.source != self.component:
            self.ignored += 1
            return None
        if raw.name == "CAMERA_FOV_STATUS":
            fov = camera_fov_status(raw)
            if fov is None:
                self.rejected += 1
                return None
            self.fov.append(t, (fov.hfov_deg, fov.vfov_deg))
            if fov.centre is not None:
                self.centre = (t, fov.centre)
            return raw.name
        if raw.name == "CAMERA_SETTINGS":
            zoom = camera_settings(raw)
            changed = None not in (zoom, self.zoom_level) and zoom != self.zoom_level
            self.zoom_level = zoom if zoom is not None else self.zoom_level
            return "zoom" if changed else raw.name
        if raw.name == "CAMERA_INFORMATION":
            info = camera_information(raw)
            if info is None:
                self.rejected += 1
                return None
            self.info = info
            return raw.name
        if raw.name == "VIDEO_STREAM_INFORMATION":
            stream = video_stream_information(raw)
            if stream is None:
                self.rejected += 1
                return None
            if self.stream is None or stream.uri or not self.stream.uri:
                self.stream = stream  # a stream with a URI is not replaced by one without
            return raw.name
        return None

    def _reject(self) -> None:
        self.rejected += 1

    def fov_at(self, t: float) -> tuple[float, float | None] | None:
        """(hfov, vfov) announced at or before ``t``; None before the first announcement."""
        found = self.fov.at_or_before(t)
        return None if found is None else found[1]

    def zoom_at(self, t: float, base_hfov_deg: float) -> float:
        """The focal-length factor for a frame at ``t`` of a camera configured at
        ``base_hfov_deg`` at its widest: the announced FOV at ``t`` relative to the camera's own
        widest (`wide_hfov_deg`; without one, relative to ``base_hfov_deg``), so a calibrated
        configuration is kept at the wide end and follows the zoom. 1.0 before any FOV."""
        fov = self.fov_at(t)
        if fov is None:
            return 1.0
        wide = self.wide_hfov_deg() or base_hfov_deg
        return zoom_factor(wide, fov[0])

    def mismatches(
        self, hfov_deg: float, width: int, height: int, tolerance_deg: float
    ) -> list[str]:
        """Where the configured geometry (``camera.hfov_deg`` or fx, width, height) disagrees
        with the announced one: one phrase each, empty when they agree or nothing is known."""
        out: list[str] = []
        wide = self.wide_hfov_deg()
        if wide is not None and abs(wide - hfov_deg) > tolerance_deg:
            out.append(
                f"hfov {hfov_deg:.1f}° configured, {wide:.1f}° announced "
                f"(tolerance {tolerance_deg:g}°)"
            )
        res = self.resolution()
        if res is not None and res != (width, height):
            out.append(f"resolution {width}×{height} configured, {res[0]}×{res[1]} announced")
        return out
