"""The fake vehicle's MAVLink camera: component 100 (MAV_COMP_ID_CAMERA), a zoom lens.

It sends what a gimbal camera on MAVLink sends (Siyi, Gremsy/Payload SDK, a PX4 camera
manager): its own HEARTBEAT (MAV_TYPE_CAMERA), CAMERA_SETTINGS and CAMERA_FOV_STATUS streamed
at `stream_hz` (0: only on request), and CAMERA_INFORMATION, VIDEO_STREAM_INFORMATION,
CAMERA_SETTINGS, CAMERA_FOV_STATUS in answer to MAV_CMD_REQUEST_MESSAGE addressed to it (acked
from component 100). `zoom` is the test hook: a magnification, turned into the field of view a
zoom lens of `wide_hfov_deg` has (``tan(hfov/2) = tan(wide/2) / zoom``) and into CAMERA_SETTINGS'
``zoomLevel`` (percent of `max_zoom`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl.scenario import TruePose

CAMERA_COMPONENT = mav2.MAV_COMP_ID_CAMERA
INT32_MAX = 2**31 - 1
SENSOR_H_MM = 6.17
"""A 1/2.3″ sensor's width: the focal length follows from it and the wide hfov."""


@dataclass
class CameraSpec:
    """What the camera announces; the defaults agree with sard's default `[camera]`."""

    wide_hfov_deg: float = 76.0
    width: int = 1920
    height: int = 1080
    uri: str = "rtsp://127.0.0.1:8554/sard"
    max_zoom: float = 30.0
    stream_hz: float = 1.0
    boot_offset_s: float = 12.0
    """The camera booted this long before the scenario's time 0 (its own clock)."""


class FakeCamera:
    """Encodes the camera's messages; ``send(msg, component)`` puts one on the link."""

    def __init__(
        self,
        spec: CameraSpec,
        send: Callable[[Any, int], None],
        t0: float,
        pose: Callable[[float], TruePose] | None = None,
    ) -> None:
        """``pose``: the true vehicle and gimbal at a time, for CAMERA_FOV_STATUS' image centre
        (`centre_on_ground`); without it the centre is sent as unknown."""
        self.spec = spec
        self._send = send
        self._pose = pose
        self._mav = mav2.MAVLink(None, srcSystem=1, srcComponent=CAMERA_COMPONENT)
        self._boot = t0 - spec.boot_offset_s
        self.zoom = 1.0
        """Magnification now (1 = wide): set it to zoom mid-flight."""
        self.requests: list[int] = []
        """Message ids asked for by MAV_CMD_REQUEST_MESSAGE, in order."""
        self._heartbeat_at = -math.inf
        self._stream_at = -math.inf

    def hfov_deg(self) -> float:
        half = math.radians(self.spec.wide_hfov_deg) / 2
        return math.degrees(2 * math.atan(math.tan(half) / max(self.zoom, 1e-6)))

    def vfov_deg(self) -> float:
        half = math.radians(self.spec.wide_hfov_deg) / 2
        aspect = self.spec.height / self.spec.width
        return math.degrees(2 * math.atan(math.tan(half) * aspect / max(self.zoom, 1e-6)))

    def _boot_ms(self, now: float) -> int:
        return max(0, int((now - self._boot) * 1000)) & 0xFFFFFFFF

    def tick(self, now: float) -> None:
        if now - self._heartbeat_at >= 1.0:
            self._heartbeat_at = now
            self._send(
                self._mav.heartbeat_encode(
                    mav2.MAV_TYPE_CAMERA, mav2.MAV_AUTOPILOT_INVALID, 0, 0, mav2.MAV_STATE_ACTIVE
                ),
                CAMERA_COMPONENT,
            )
        hz = self.spec.stream_hz
        if hz > 0 and now - self._stream_at >= 1.0 / hz:
            self._stream_at = now
            self._send(self._settings(now), CAMERA_COMPONENT)
            self._send(self._fov(now), CAMERA_COMPONENT)

    def command(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        """A COMMAND_LONG addressed to the camera: REQUEST_MESSAGE served, the rest
        UNSUPPORTED."""
        reply = None
        if msg.command == mav2.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(msg.param1)
            self.requests.append(msg_id)
            reply = self.requested(msg_id, now)
        result = mav2.MAV_RESULT_ACCEPTED if reply is not None else mav2.MAV_RESULT_UNSUPPORTED
        self._send(
            self._mav.command_ack_encode(msg.command, result, 0, 0, src[0], src[1]),
            CAMERA_COMPONENT,
        )
        if reply is not None:
            self._send(reply, CAMERA_COMPONENT)

    def requested(self, msg_id: int, now: float) -> Any | None:
        s = self.spec
        if msg_id == mav2.MAVLINK_MSG_ID_CAMERA_INFORMATION:
            focal = SENSOR_H_MM / (2 * math.tan(math.radians(s.wide_hfov_deg) / 2))
            sensor_v = SENSOR_H_MM * s.height / s.width
            return self._mav.camera_information_encode(
                self._boot_ms(now), _chars(b"sitl", 32), _chars(b"fake-zoom", 32), 1,
                focal, SENSOR_H_MM, sensor_v, s.width, s.height, 0,
                mav2.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM, 0, b"",
            )  # fmt: skip
        if msg_id == mav2.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION:
            return self._mav.video_stream_information_encode(
                1, 1, mav2.VIDEO_STREAM_TYPE_RTSP, mav2.VIDEO_STREAM_STATUS_FLAGS_RUNNING,
                30.0, s.width, s.height, 4_000_000, 0, round(s.wide_hfov_deg), b"main",
                s.uri.encode(), mav2.VIDEO_STREAM_ENCODING_H264,
            )  # fmt: skip
        if msg_id == mav2.MAVLINK_MSG_ID_CAMERA_SETTINGS:
            return self._settings(now)
        if msg_id == mav2.MAVLINK_MSG_ID_CAMERA_FOV_STATUS:
            return self._fov(now)
        return None

    def _settings(self, now: float) -> Any:
        level = 100.0 * (self.zoom - 1.0) / max(self.spec.max_zoom - 1.0, 1e-6)
        return self._mav.camera_settings_encode(
            self._boot_ms(now), mav2.CAMERA_MODE_VIDEO, min(100.0, max(0.0, level)), 0.0
        )

    def _fov(self, now: float) -> Any:
        p = None if self._pose is None else self._pose(now)
        centre = None if p is None else centre_on_ground(p)
        lat, lon = (
            (INT32_MAX, INT32_MAX)
            if centre is None
            else (round(centre[0] * 1e7), round(centre[1] * 1e7))
        )
        here = (
            (INT32_MAX, INT32_MAX, 0)
            if p is None
            else (round(p.lat_deg * 1e7), round(p.lon_deg * 1e7), round(p.alt_amsl_m * 1000))
        )
        return self._mav.camera_fov_status_encode(
            self._boot_ms(now), *here, lat, lon, 0,
            (1.0, 0.0, 0.0, 0.0), self.hfov_deg(), self.vfov_deg(),
        )  # fmt: skip


EARTH_RADIUS_M = 6_371_008.8


def centre_on_ground(p: TruePose) -> tuple[float, float] | None:
    """Where the optical axis meets flat ground at home's height, from the true earth-frame
    gimbal (the fake's own geometry, not sard's); None at or above 1° below the horizon."""
    down = -p.gimbal_pitch_deg
    if down <= 1.0 or p.alt_rel_m <= 0:
        return None
    reach = p.alt_rel_m / math.tan(math.radians(down))
    yaw = math.radians(p.gimbal_yaw_deg)
    north, east = reach * math.cos(yaw), reach * math.sin(yaw)
    lat = p.lat_deg + math.degrees(north / EARTH_RADIUS_M)
    lon = p.lon_deg + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(p.lat_deg))))
    return lat, lon


def _chars(text: bytes, n: int) -> list[int]:
    return list(text.ljust(n, b"\0"))[:n]
