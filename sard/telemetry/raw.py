"""The pose messages as MAVLink has them: fields, sender and ``time_boot_ms``, through MAVSDK's
MavlinkDirect plugin.

Why not MAVSDK's Telemetry and Gimbal plugins for these: they hand over values without the
sender's ``time_boot_ms`` (so a sample can only be stamped on arrival, late by the link's delay
and jitter), and the Gimbal plugin turns a vehicle-frame gimbal into ``quaternion_north`` with
whatever ATTITUDE yaw arrived last. MavlinkDirect (MAVSDK 4, libmav) gives every field of a
message and its sender, parsed, where sard's own socket or stream has bytes only. So the hub
subscribes here to GLOBAL_POSITION_INT, ATTITUDE_QUATERNION, ATTITUDE,
GIMBAL_DEVICE_ATTITUDE_STATUS and MOUNT_ORIENTATION, stamps each sample with its sender's clock
mapped to `time.monotonic()` (`Stamper`, `sard.telemetry.clock`), and composes a vehicle-frame
gimbal with the attitude at the sample's own time (`PoseBuffer.pose_at`).

Parsers return ``None`` for a message without the fields they need (a malformed JSON, a field
missing): the hub counts it as rejected, like a NaN.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Literal

import structlog

from sard.telemetry.buffer import PoseBuffer, PositionSample, Quat, Series, quat_from_euler_deg
from sard.telemetry.clock import BootClock

log = structlog.get_logger("sard.telemetry")

GIMBAL_DEVICE_FLAGS_YAW_LOCK = 16
GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME = 32
GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME = 64

Source = tuple[int, int]


@dataclass(frozen=True, slots=True)
class Raw:
    """One received message: its name, sender (system, component) and fields."""

    name: str
    source: Source
    fields: dict[str, Any]

    @property
    def boot_ms(self) -> int | None:
        value = self.fields.get("time_boot_ms")
        return value if isinstance(value, int) and not isinstance(value, bool) else None


def parse(name: str, system_id: int, component_id: int, fields_json: str) -> Raw | None:
    """A MavlinkDirect message as `Raw`; ``None`` when its JSON is not an object."""
    try:
        fields = json.loads(fields_json)
    except (ValueError, RecursionError):
        return None
    if not isinstance(fields, dict):
        return None
    return Raw(name, (int(system_id), int(component_id)), fields)


def _num(fields: dict[str, Any], *names: str) -> list[float] | None:
    out: list[float] = []
    for n in names:
        v = fields.get(n)
        if isinstance(v, bool) or not isinstance(v, int | float):
            return None
        out.append(float(v))
    return out


def _quat(value: Any) -> Quat | None:
    if not isinstance(value, list) or len(value) != 4:
        return None
    if not all(isinstance(c, int | float) and not isinstance(c, bool) for c in value):
        return None
    return (float(value[0]), float(value[1]), float(value[2]), float(value[3]))


def position(raw: Raw) -> PositionSample | None:
    """GLOBAL_POSITION_INT: degE7, mm above MSL and above home."""
    v = _num(raw.fields, "lat", "lon", "relative_alt", "alt")
    if v is None:
        return None
    return PositionSample(v[0] * 1e-7, v[1] * 1e-7, v[2] / 1000.0, v[3] / 1000.0)


def attitude_quaternion(raw: Raw) -> Quat | None:
    """ATTITUDE_QUATERNION (q1 = w): body FRD → NED."""
    v = _num(raw.fields, "q1", "q2", "q3", "q4")
    return None if v is None else (v[0], v[1], v[2], v[3])


def attitude_euler(raw: Raw) -> Quat | None:
    """ATTITUDE's roll, pitch, yaw (rad) as a body → NED quaternion."""
    v = _num(raw.fields, "roll", "pitch", "yaw")
    if v is None or not all(math.isfinite(x) for x in v):
        return None
    return quat_from_euler_deg(math.degrees(v[2]), math.degrees(v[1]), math.degrees(v[0]))


GimbalFrame = Literal["earth", "vehicle"]


@dataclass(frozen=True, slots=True)
class GimbalReport:
    """A gimbal's attitude: camera → NED (earth) or → a heading-aligned frame (vehicle:
    roll and pitch to the horizon, yaw from the vehicle's nose)."""

    gimbal: int
    """`gimbal_device_id`, or the sender's component id when that is 0."""
    q: Quat
    frame: GimbalFrame


def gimbal_frame(flags: int) -> GimbalFrame:
    """The yaw frame of GIMBAL_DEVICE_ATTITUDE_STATUS's quaternion, per the MAVLink spec: the
    IN_VEHICLE/IN_EARTH flags; neither set (older gimbals): YAW_LOCK means earth."""
    if flags & GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME:
        return "vehicle"
    if flags & GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME:
        return "earth"
    return "earth" if flags & GIMBAL_DEVICE_FLAGS_YAW_LOCK else "vehicle"


def gimbal_device(raw: Raw) -> GimbalReport | None:
    """GIMBAL_DEVICE_ATTITUDE_STATUS."""
    q = _quat(raw.fields.get("q"))
    flags = raw.fields.get("flags")
    if q is None or not isinstance(flags, int):
        return None
    device = raw.fields.get("gimbal_device_id")
    gimbal = device if isinstance(device, int) and device > 0 else raw.source[1]
    return GimbalReport(gimbal, q, gimbal_frame(flags))


def mount_orientation(raw: Raw) -> GimbalReport | None:
    """MOUNT_ORIENTATION (gimbal protocol v1, deg): roll/pitch to the horizon, yaw from the
    nose; its ``yaw_absolute`` is unused (an extension older senders leave at 0)."""
    v = _num(raw.fields, "roll", "pitch", "yaw")
    if v is None or not all(math.isfinite(x) for x in v):
        return None
    return GimbalReport(raw.source[1], quat_from_euler_deg(v[2], v[1], v[0]), "vehicle")


MAX_LAG_S = 1.0
"""A mapped time further than this before its arrival is not believed: a sender whose clock
stands still or creeps (``time_boot_ms`` always 0, a broken proxy) would map ever further back."""


class Stamper:
    """Each sender's `BootClock`; `stamp` gives a sample's time on the monotonic clock (its own
    ``time_boot_ms`` mapped, or the arrival with ``timestamps = "arrival"``, without a boot time,
    or when the mapping puts it more than `MAX_LAG_S` before its arrival)."""

    def __init__(self, mode: Literal["autopilot", "arrival"] = "autopilot") -> None:
        self.mode = mode
        self.clocks: dict[Source, BootClock] = {}
        self.unaligned = 0
        """Samples stamped on arrival for want of a believable ``time_boot_ms`` (in
        ``autopilot`` mode)."""

    def stamp(self, raw: Raw, arrival: float) -> float:
        boot_ms = raw.boot_ms
        if self.mode == "arrival":
            return arrival
        if boot_ms is None:
            self.unaligned += 1
            return arrival
        clock = self.clocks.get(raw.source)
        if clock is None:
            if len(self.clocks) >= 16:  # a flood of spoofed senders stays bounded
                self.unaligned += 1
                return arrival
            clock = self.clocks[raw.source] = BootClock()
        mapped = clock.observe(boot_ms, arrival)
        if arrival - mapped > MAX_LAG_S:
            self.unaligned += 1
            return arrival
        return mapped


SERIES_OF = {
    "GLOBAL_POSITION_INT": "position",
    "ATTITUDE_QUATERNION": "attitude",
    "ATTITUDE": "attitude",
    "GIMBAL_DEVICE_ATTITUDE_STATUS": "gimbal",
    "MOUNT_ORIENTATION": "gimbal",
}
QUATERNION_GAP_S = 1.0
"""With no ATTITUDE_QUATERNION this long, ATTITUDE feeds the pose's attitude: ArduPilot streams
the quaternion only by SET_MESSAGE_INTERVAL."""


class PoseFeed:
    """Raw pose messages → the `PoseBuffer`, each stamped by the `Stamper`.

    The gimbal is one gimbal: ``gimbal_id`` (config) or the first one heard, locked in; reports
    of others are ignored. MOUNT_ORIENTATION (gimbal protocol v1) feeds the gimbal only while no
    GIMBAL_DEVICE_ATTITUDE_STATUS has come from the chosen gimbal.
    """

    def __init__(self, buffer: PoseBuffer, stamper: Stamper, gimbal_id: int | None) -> None:
        self.buffer = buffer
        self.stamper = stamper
        self.gimbal_id = gimbal_id
        self.gimbal_v2 = False
        self.ignored = 0
        """Gimbal reports from another gimbal than the chosen one."""
        self._quaternion_at = -math.inf

    def take(self, raw: Raw, arrival: float) -> bool:
        """File ``raw``; False when it is corrupt (counted as rejected in its series)."""
        t = self.stamper.stamp(raw, arrival)
        b = self.buffer
        if raw.name == "GLOBAL_POSITION_INT":
            pos = position(raw)
            return b.add_position(t, pos) if pos is not None else _reject(b.position)
        if raw.name == "ATTITUDE_QUATERNION":
            self._quaternion_at = t
            q = attitude_quaternion(raw)
            return b.add_attitude(t, q) if q is not None else _reject(b.attitude)
        if raw.name == "ATTITUDE":
            if t - self._quaternion_at <= QUATERNION_GAP_S:
                return True  # the quaternion is streaming: ATTITUDE is not needed
            q = attitude_euler(raw)
            return b.add_attitude(t, q) if q is not None else _reject(b.attitude)
        report = gimbal_device(raw) if raw.name == "GIMBAL_DEVICE_ATTITUDE_STATUS" else None
        if raw.name == "MOUNT_ORIENTATION":
            if self.gimbal_v2:
                return True
            report = mount_orientation(raw)
        if report is None:
            return _reject(b.gimbal)
        if self.gimbal_id is None:
            self.gimbal_id = report.gimbal
            log.info("gimbal_chosen", gimbal=report.gimbal, message=raw.name, frame=report.frame)
        if report.gimbal != self.gimbal_id:
            self.ignored += 1
            return True
        self.gimbal_v2 = self.gimbal_v2 or raw.name == "GIMBAL_DEVICE_ATTITUDE_STATUS"
        return b.add_gimbal(t, report.q, vehicle_frame=report.frame == "vehicle")


def _reject(series: Series[Any]) -> bool:
    series.reject()
    return False
