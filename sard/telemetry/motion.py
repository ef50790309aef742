"""Quaternion pieces for time-aligned poses: composing a vehicle-frame gimbal with the vehicle's
heading, and the rates (ground velocity, turn rate about down) the fix's timing term needs.

Quaternions are ``(w, x, y, z)`` Hamilton, body → NED, as in `sard.telemetry.buffer`.
"""

from __future__ import annotations

import math

from sard.earth import EARTH_RADIUS_M

Quat = tuple[float, float, float, float]


def quat_mul(a: Quat, b: Quat) -> Quat:
    """The rotation ``b`` then ``a`` (Hamilton product ``a ⊗ b``)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def heading_quat(q: Quat) -> Quat:
    """The yaw-only part of a body → NED quaternion: the heading-aligned frame a vehicle-frame
    gimbal reports in (MAVLink: yaw relative to the vehicle's heading, roll and pitch to the
    horizon)."""
    w, x, y, z = q
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def earth_from_vehicle_frame(vehicle_q: Quat, gimbal_q: Quat) -> Quat:
    """A vehicle-frame gimbal quaternion turned to the earth frame with ``vehicle_q``'s heading
    (both at the same time)."""
    return quat_mul(heading_quat(vehicle_q), gimbal_q)


def turn_rate_dps(a: Quat, b: Quat, dt_s: float) -> float:
    """Rotation rate about NED down (deg/s, clockwise seen from above positive) from ``a`` to
    ``b``, ``dt_s`` apart: how fast the camera's footprint turns about the vehicle, also for a
    camera looking straight down (where its yaw angle is undefined)."""
    if not dt_s > 0:
        return 0.0
    aw, ax, ay, az = a
    d = quat_mul(b, (aw, -ax, -ay, -az))  # a → b, in the NED frame
    if d[0] < 0:
        d = (-d[0], -d[1], -d[2], -d[3])
    s = math.sqrt(d[1] * d[1] + d[2] * d[2] + d[3] * d[3])
    if s < 1e-12:
        return 0.0
    angle = 2 * math.atan2(s, d[0])
    return math.degrees(angle * d[3] / s) / dt_s


def velocity_ne(
    lat_a: float, lon_a: float, lat_b: float, lon_b: float, dt_s: float
) -> tuple[float, float]:
    """North and east ground speed (m/s) between two positions ``dt_s`` apart (local flat
    Earth: the positions are a fraction of a second apart)."""
    if not dt_s > 0:
        return 0.0, 0.0
    dlon = (lon_b - lon_a + 540.0) % 360.0 - 180.0
    north = math.radians(lat_b - lat_a) * EARTH_RADIUS_M
    east = math.radians(dlon) * EARTH_RADIUS_M * math.cos(math.radians((lat_a + lat_b) / 2))
    return north / dt_s, east / dt_s
