"""Time-indexed telemetry history and `pose_at`: the vehicle and gimbal at a frame's capture time.

Pure logic, no I/O: the hub's stream tasks append samples stamped with `time.monotonic()` (the
clock the camera stamps frames with); `PoseBuffer.pose_at(t)` interpolates position linearly,
and the attitude and gimbal quaternions by slerp, and refuses with a reason (`PoseUnavailable`)
when the nearest sample of any stream it needs is more than ``staleness_s`` away from ``t``.

Conventions: quaternions are ``(w, x, y, z)`` Hamilton, rotating a body vector into local NED
(MAVLink's ATTITUDE_QUATERNION). Angles in degrees; yaw 0 = north, clockwise, in [0, 360);
pitch positive nose-up. The gimbal quaternion is the camera frame (x along the optical axis,
y right, z down) to NED — the *earth frame* — so gimbal yaw is a bearing from north and pitch
−90 is nadir, whatever the vehicle's heading. A gimbal that reports in the *vehicle frame* (yaw
from the nose: ArduPilot, MOUNT_ORIENTATION) is stored as reported and turned to the earth frame
in `pose_at` with the vehicle's heading interpolated at the same time ``t``, not with whichever
heading arrived last.

Sample times are the autopilot's own (``time_boot_ms`` mapped to the monotonic clock by
`sard.telemetry.clock`) where the message has one, else the arrival time.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from sard.errors import RuntimeFailure
from sard.telemetry.motion import earth_from_vehicle_frame, turn_rate_dps, velocity_ne

Quat = tuple[float, float, float, float]
T = TypeVar("T")

MIN_FIX_3D = 3
"""MAVLink GPS_FIX_TYPE_3D_FIX: the least fix a geolocation may use."""
MOTION_SPAN_S = 0.25
"""Velocity and turn rate at ``t`` are measured over the samples within ±this of ``t``."""


class PoseUnavailable(RuntimeFailure):
    """No pose for the requested time; ``stream`` names the culprit, the message says why."""

    def __init__(self, stream: str, reason: str) -> None:
        self.stream = stream
        self.reason = reason
        super().__init__(f"no pose: {stream}: {reason}")


@dataclass(frozen=True, slots=True)
class PositionSample:
    lat_deg: float
    lon_deg: float
    alt_rel_m: float
    """Above home (MAVLink ``relative_alt``)."""
    alt_amsl_m: float


@dataclass(frozen=True, slots=True)
class GpsSample:
    fix_type: int
    """MAVLink GPS_FIX_TYPE: 0 no GPS, 1 no fix, 2 2D, 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed."""
    satellites: int


@dataclass(frozen=True, slots=True)
class GimbalSample:
    q: Quat
    """Camera → NED (earth frame), or → the heading-aligned frame when ``vehicle_frame``."""
    vehicle_frame: bool = False


@dataclass(frozen=True, slots=True)
class Pose:
    """Where the vehicle was and where its camera looked at time ``t``."""

    t: float
    """`time.monotonic()` seconds: the same clock as the camera's frame stamps."""
    lat_deg: float
    lon_deg: float
    alt_rel_m: float
    """Metres above home."""
    alt_amsl_m: float
    q: Quat
    """Vehicle attitude, body (FRD) → NED, (w, x, y, z)."""
    yaw_deg: float
    """0 = north, clockwise, [0, 360)."""
    pitch_deg: float
    """Positive nose-up."""
    roll_deg: float
    """Positive right wing down."""
    gimbal_q: Quat | None
    """Camera frame → NED (earth frame); ``None`` when no gimbal is required and none seen, and
    always on a fixed mount (`PoseBuffer` ``gimbal=False``)."""
    gimbal_yaw_deg: float | None
    """Earth frame: bearing of the optical axis from north, clockwise, [0, 360)."""
    gimbal_pitch_deg: float | None
    """Earth frame: 0 = horizon, −90 = nadir."""
    gimbal_roll_deg: float | None
    fix_type: int
    satellites: int
    age_s: float
    """Largest distance in time between ``t`` and the nearest sample used (s)."""
    velocity_ne: tuple[float, float] = (0.0, 0.0)
    """Ground velocity north, east (m/s) around ``t``: the timing term of a fix's uncertainty."""
    turn_rate_dps: float = 0.0
    """The camera's rotation rate about down (deg/s) around ``t``: ditto."""


# --------------------------------------------------------------------------- math
def normalize(q: Quat) -> Quat | None:
    """Unit quaternion, or ``None`` when ``q`` is non-finite or not within 10 % of unit norm."""
    if not all(math.isfinite(c) for c in q):
        return None
    n = math.sqrt(sum(c * c for c in q))
    if not 0.9 <= n <= 1.1:
        return None
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def slerp(a: Quat, b: Quat, k: float) -> Quat:
    """Spherical interpolation from ``a`` (k=0) to ``b`` (k=1) along the shorter arc."""
    dot = sum(x * y for x, y in zip(a, b, strict=True))
    if dot < 0:
        b = (-b[0], -b[1], -b[2], -b[3])
        dot = -dot
    if dot > 0.9995:
        out = tuple(x + k * (y - x) for x, y in zip(a, b, strict=True))
        n = math.sqrt(sum(c * c for c in out))
        return (out[0] / n, out[1] / n, out[2] / n, out[3] / n)
    theta = math.acos(min(1.0, dot))
    s = math.sin(theta)
    wa, wb = math.sin((1 - k) * theta) / s, math.sin(k * theta) / s
    return (
        wa * a[0] + wb * b[0],
        wa * a[1] + wb * b[1],
        wa * a[2] + wb * b[2],
        wa * a[3] + wb * b[3],
    )


def euler_deg(q: Quat) -> tuple[float, float, float]:
    """(yaw, pitch, roll) in degrees of a body→NED quaternion, ZYX order; yaw in [0, 360)."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return math.degrees(yaw) % 360.0, math.degrees(pitch), math.degrees(roll)


def quat_from_euler_deg(yaw: float, pitch: float, roll: float) -> Quat:
    """Inverse of `euler_deg`."""
    cr, sr = math.cos(math.radians(roll) / 2), math.sin(math.radians(roll) / 2)
    cp, sp = math.cos(math.radians(pitch) / 2), math.sin(math.radians(pitch) / 2)
    cy, sy = math.cos(math.radians(yaw) / 2), math.sin(math.radians(yaw) / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def valid_position(s: PositionSample) -> bool:
    """Finite, on Earth, and within −1 km … 20 km: anything else is a corrupt message."""
    return (
        all(math.isfinite(v) for v in (s.lat_deg, s.lon_deg, s.alt_rel_m, s.alt_amsl_m))
        and -90.0 <= s.lat_deg <= 90.0
        and -180.0 <= s.lon_deg <= 180.0
        and -1000.0 <= s.alt_amsl_m <= 20000.0
        and -1000.0 <= s.alt_rel_m <= 20000.0
        and not (s.lat_deg == 0.0 and s.lon_deg == 0.0)
    )


def _lerp_gimbal(a: GimbalSample, b: GimbalSample, k: float) -> GimbalSample:
    if a.vehicle_frame != b.vehicle_frame:  # the gimbal switched frame (yaw lock toggled)
        return a if k < 0.5 else b
    return GimbalSample(slerp(a.q, b.q, k), a.vehicle_frame)


def _lerp_position(a: PositionSample, b: PositionSample, k: float) -> PositionSample:
    dlon = (b.lon_deg - a.lon_deg + 540.0) % 360.0 - 180.0  # across the antimeridian
    lon = (a.lon_deg + k * dlon + 540.0) % 360.0 - 180.0
    return PositionSample(
        a.lat_deg + k * (b.lat_deg - a.lat_deg),
        lon,
        a.alt_rel_m + k * (b.alt_rel_m - a.alt_rel_m),
        a.alt_amsl_m + k * (b.alt_amsl_m - a.alt_amsl_m),
    )


# --------------------------------------------------------------------------- series
class Series(Generic[T]):
    """A ring buffer of ``(t, value)`` in arrival order, pruned to the last ``horizon_s``."""

    def __init__(self, name: str, horizon_s: float, maxlen: int = 4096) -> None:
        self.name = name
        self.horizon_s = horizon_s
        self._t: deque[float] = deque(maxlen=maxlen)
        self._v: deque[T] = deque(maxlen=maxlen)
        self.count = 0
        self.rejected = 0
        """Samples refused as corrupt (NaN, inf, impossible) or out of order."""

    def __len__(self) -> int:
        return len(self._t)

    def append(self, t: float, value: T) -> None:
        """Add a sample; one that arrived out of order (a reordered datagram, stamped with its
        own time) goes into its place, one older than everything held is rejected."""
        if self._t and t < self._t[-1]:
            if t < self._t[0] or len(self._t) == self._t.maxlen:
                self.rejected += 1
                return
            i = bisect.bisect_right(self._t, t)
            self._t.insert(i, t)
            self._v.insert(i, value)
            self.count += 1
            return
        self._t.append(t)
        self._v.append(value)
        self.count += 1
        while self._t and self._t[0] < t - self.horizon_s:
            self._t.popleft()
            self._v.popleft()

    def reject(self) -> None:
        self.rejected += 1

    def latest(self) -> tuple[float, T] | None:
        return (self._t[-1], self._v[-1]) if self._t else None

    def span(self, t: float, half_s: float) -> tuple[float, float] | None:
        """``[t − half_s, t + half_s]`` slid into the samples held (``t`` past the newest: the
        newest ``2·half_s``), shortened to what is held; None with less than two samples."""
        if len(self._t) < 2:
            return None
        first, last = self._t[0], self._t[-1]
        width = min(2 * half_s, last - first)
        a = min(max(t - half_s, first), last - width)
        return (a, a + width) if width > 0 else None

    def rate_hz(self, now: float, window_s: float = 2.0) -> float:
        """Samples per second over the last ``window_s``."""
        i = bisect.bisect_left(self._t, now - window_s)
        return (len(self._t) - i) / window_s

    def around(
        self, t: float, staleness_s: float, lerp: Callable[[T, T, float], T]
    ) -> tuple[T, float]:
        """The value at ``t`` and the distance to its nearest sample, or `PoseUnavailable`.

        Interpolates between the samples either side of ``t``; holds the nearest one beyond
        either end and across a gap wider than ``2 × staleness_s`` (no bridging a lost link).
        """
        if not self._t:
            raise PoseUnavailable(self.name, "no sample received")
        i = bisect.bisect_left(self._t, t)
        if i < len(self._t) and self._t[i] == t:
            return self._v[i], 0.0
        before = i - 1 if i > 0 else None
        after = i if i < len(self._t) else None
        d_before = t - self._t[before] if before is not None else math.inf
        d_after = self._t[after] - t if after is not None else math.inf
        nearest = min(d_before, d_after)
        if nearest > staleness_s:
            where = "newest" if after is None else ("oldest" if before is None else "nearest")
            raise PoseUnavailable(
                self.name, f"{where} sample is {nearest:.3f} s from t (limit {staleness_s:g} s)"
            )
        if before is None or after is None or d_before + d_after > 2 * staleness_s:
            j = before if d_before <= d_after else after
            assert j is not None
            return self._v[j], nearest
        k = d_before / (d_before + d_after)
        return lerp(self._v[before], self._v[after], k), nearest

    def at_or_before(self, t: float) -> tuple[float, T] | None:
        i = bisect.bisect_right(self._t, t)
        if i == 0:
            return None
        return self._t[i - 1], self._v[i - 1]


# --------------------------------------------------------------------------- buffer
class PoseBuffer:
    """The streams `pose_at` needs: position, attitude, gimbal and GPS fix."""

    def __init__(
        self,
        *,
        horizon_s: float = 10.0,
        staleness_s: float = 0.5,
        gps_staleness_s: float = 3.0,
        require_gimbal: bool = True,
        min_fix_type: int = MIN_FIX_3D,
        gimbal: bool = True,
    ) -> None:
        """``gimbal=False``: the camera is hard-mounted (``camera.mount = "fixed"``): a pose
        never reads the gimbal stream, so a gimbal's samples neither refuse nor turn it."""
        self.staleness_s = staleness_s
        self.gps_staleness_s = gps_staleness_s
        self.use_gimbal = gimbal
        self.require_gimbal = require_gimbal and gimbal
        self.min_fix_type = min_fix_type
        self.position: Series[PositionSample] = Series("position", horizon_s)
        self.attitude: Series[Quat] = Series("attitude", horizon_s)
        self.gimbal: Series[GimbalSample] = Series("gimbal", horizon_s)
        self.gps: Series[GpsSample] = Series("gps", horizon_s)

    def add_position(self, t: float, s: PositionSample) -> bool:
        """Append, or count as rejected and return False when ``s`` is corrupt."""
        if not valid_position(s):
            self.position.reject()
            return False
        self.position.append(t, s)
        return True

    def add_attitude(self, t: float, q: Quat) -> bool:
        return self._add_quat(self.attitude, t, q)

    def add_gimbal(self, t: float, q: Quat, *, vehicle_frame: bool = False) -> bool:
        """Append a gimbal attitude in the earth frame, or relative to the vehicle's heading."""
        unit = normalize(q)
        if unit is None:
            self.gimbal.reject()
            return False
        self.gimbal.append(t, GimbalSample(unit, vehicle_frame))
        return True

    def add_gps(self, t: float, s: GpsSample) -> None:
        self.gps.append(t, s)

    @staticmethod
    def _add_quat(series: Series[Quat], t: float, q: Quat) -> bool:
        unit = normalize(q)
        if unit is None:
            series.reject()
            return False
        series.append(t, unit)
        return True

    def position_at(self, t: float) -> tuple[PositionSample, float | None]:
        """The vehicle's position at ``t`` and its heading where the attitude is fresh there
        too, or `PoseUnavailable`: what a person without a camera pose is reported with (the
        GPS fix type is not checked: the position is where to look, not a fix)."""
        if not math.isfinite(t):
            raise PoseUnavailable("time", "t is not finite")
        pos, _ = self.position.around(t, self.staleness_s, _lerp_position)
        try:
            q, _ = self.attitude.around(t, self.staleness_s, slerp)
        except PoseUnavailable:
            return pos, None
        return pos, euler_deg(q)[0]

    def pose_at(self, t: float) -> Pose:
        """The interpolated pose at ``t`` (monotonic s), or `PoseUnavailable` with the reason."""
        if not math.isfinite(t):
            raise PoseUnavailable("time", "t is not finite")
        pos, age_p = self.position.around(t, self.staleness_s, _lerp_position)
        q, age_q = self.attitude.around(t, self.staleness_s, slerp)
        gps = self.gps.at_or_before(t) or self.gps.latest()
        if gps is None:
            raise PoseUnavailable("gps", "no GPS info received")
        if abs(t - gps[0]) > self.gps_staleness_s:
            raise PoseUnavailable(
                "gps",
                f"GPS info is {abs(t - gps[0]):.3f} s from t (limit {self.gps_staleness_s:g} s)",
            )
        if gps[1].fix_type < self.min_fix_type:
            raise PoseUnavailable("gps", f"fix type {gps[1].fix_type} < {self.min_fix_type}")
        gq: Quat | None = None
        age_g = 0.0
        if self.require_gimbal or (self.use_gimbal and len(self.gimbal)):
            gq, age_g = self._gimbal_at(t, q)
        yaw, pitch, roll = euler_deg(q)
        g_yaw = g_pitch = g_roll = None
        if gq is not None:
            g_yaw, g_pitch, g_roll = euler_deg(gq)
        return Pose(
            t=t,
            lat_deg=pos.lat_deg,
            lon_deg=pos.lon_deg,
            alt_rel_m=pos.alt_rel_m,
            alt_amsl_m=pos.alt_amsl_m,
            q=q,
            yaw_deg=yaw,
            pitch_deg=pitch,
            roll_deg=roll,
            gimbal_q=gq,
            gimbal_yaw_deg=g_yaw,
            gimbal_pitch_deg=g_pitch,
            gimbal_roll_deg=g_roll,
            fix_type=gps[1].fix_type,
            satellites=gps[1].satellites,
            age_s=max(age_p, age_q, age_g),
            velocity_ne=self._velocity(t),
            turn_rate_dps=self._turn_rate(t, gq is not None),
        )

    def _gimbal_at(self, t: float, q: Quat) -> tuple[Quat, float]:
        """The gimbal at ``t`` in the earth frame: a vehicle-frame one composed with the
        vehicle's attitude ``q`` at the same ``t``."""
        g, age = self.gimbal.around(t, self.staleness_s, _lerp_gimbal)
        return (earth_from_vehicle_frame(q, g.q) if g.vehicle_frame else g.q), age

    def _velocity(self, t: float) -> tuple[float, float]:
        span = self.position.span(t, MOTION_SPAN_S)
        if span is None:
            return 0.0, 0.0
        try:
            a, _ = self.position.around(span[0], self.staleness_s, _lerp_position)
            b, _ = self.position.around(span[1], self.staleness_s, _lerp_position)
        except PoseUnavailable:
            return 0.0, 0.0
        return velocity_ne(a.lat_deg, a.lon_deg, b.lat_deg, b.lon_deg, span[1] - span[0])

    def _turn_rate(self, t: float, gimbal: bool) -> float:
        """How fast the camera turns about down: the gimbal's earth-frame attitude where there
        is one, else the vehicle's."""
        span = (self.gimbal if gimbal else self.attitude).span(t, MOTION_SPAN_S)
        if span is None:
            return 0.0
        try:
            ends = []
            for at in span:
                q, _ = self.attitude.around(at, self.staleness_s, slerp)
                ends.append(self._gimbal_at(at, q)[0] if gimbal else q)
        except PoseUnavailable:
            return 0.0
        return turn_rate_dps(ends[0], ends[1], span[1] - span[0])
