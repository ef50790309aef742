"""What the fake autopilot sends unasked: its telemetry streams, and the messages sent on request.

Two parts, because a real autopilot keeps them apart too. `Schedule` is *when*: a table of
stream → period, started from a rate table (`default_rates_hz`: today's rates per flavour) and
changed by SET_MESSAGE_INTERVAL; an autopilot that streams nothing until asked is another rate
table given to the same `Schedule`. `Telemetry` is *what*: each message encoded from the
scenario's true pose at the moment it is due, with the `faults` applied (no heartbeat, no GPS,
corrupted values).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, Literal

from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl.autopilot.faults import Faults
from sitl.scenario import Flavour, Scenario, TruePose

HEARTBEAT = mav2.MAVLINK_MSG_ID_HEARTBEAT

# message id → (stream name, default rate Hz for ardupilot, for px4); 0 Hz: only when a rate
# is requested (ArduPilot sends no ATTITUDE_QUATERNION until asked)
STREAMS: dict[int, tuple[str, float, float]] = {
    HEARTBEAT: ("heartbeat", 1.0, 1.0),
    mav2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: ("global_position_int", 10.0, 10.0),
    mav2.MAVLINK_MSG_ID_ATTITUDE: ("attitude", 10.0, 10.0),
    mav2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: ("attitude_quaternion", 0.0, 10.0),
    mav2.MAVLINK_MSG_ID_GPS_RAW_INT: ("gps_raw_int", 5.0, 5.0),
    mav2.MAVLINK_MSG_ID_SYS_STATUS: ("sys_status", 1.0, 1.0),
    mav2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: ("extended_sys_state", 2.0, 2.0),
    mav2.MAVLINK_MSG_ID_HOME_POSITION: ("home_position", 0.5, 0.5),
    mav2.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS: ("gimbal_manager_status", 1.0, 1.0),
    mav2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS: (
        "gimbal_device_attitude_status",
        10.0,
        10.0,
    ),
    mav2.MAVLINK_MSG_ID_MOUNT_ORIENTATION: ("mount_orientation", 10.0, 10.0),
    mav2.MAVLINK_MSG_ID_TERRAIN_REPORT: ("terrain_report", 1.0, 0.0),  # PX4 has none
    mav2.MAVLINK_MSG_ID_RC_CHANNELS: ("rc_channels", 2.0, 2.0),
}

CAPABILITIES = (
    mav2.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mav2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mav2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mav2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)

# (unarmed, armed hover, armed survey) custom modes; PX4 packs main mode << 16 | sub mode << 24.
MODES: dict[Flavour, tuple[int, int, int]] = {
    "ardupilot": (0, 5, 3),  # STABILIZE, LOITER, AUTO
    "px4": (3 << 16, (4 << 16) | (3 << 24), (4 << 16) | (4 << 24)),  # POSCTL, HOLD, MISSION
}

GIMBAL_DEVICE_ID = 1
"""ArduPilot-style: the autopilot (component 1) is the gimbal manager of a non-MAVLink gimbal 1."""

CONNECTING_HEARTBEAT_S = 0.25
"""The heartbeat period until a GCS answers (when slower): tests connect at once."""


def default_rates_hz(flavour: Flavour) -> dict[int, float]:
    """Each stream's rate in Hz for ``flavour``, as the fake streams from boot."""
    column = 2 if flavour == "px4" else 1
    return {msg_id: float(row[column]) for msg_id, row in STREAMS.items()}


def _period_s(hz: float) -> float:
    return 1.0 / hz if hz > 0 else 0.0


class Schedule:
    """When each stream is next due; a period of 0 s means the stream is not sent.

    The heartbeat keeps its rate (1 Hz in every table): ``rate_scale`` thins the data streams
    only, and SET_MESSAGE_INTERVAL cannot change it. With ``keep_faster`` (PX4 onboard) a
    request for a slower rate than the boot rate is accepted and ignored.
    """

    def __init__(
        self, rates_hz: Mapping[int, float], *, rate_scale: float = 1.0, keep_faster: bool = False
    ) -> None:
        self._default = {
            msg_id: _period_s(hz if msg_id == HEARTBEAT else hz * rate_scale)
            for msg_id, hz in rates_hz.items()
        }
        self._period = dict(self._default)
        self._due: dict[int, float] = {}
        self._keep_faster = keep_faster

    def reset(self) -> None:
        """Back to the boot rates (a reboot forgets every requested interval)."""
        self._period = dict(self._default)

    def period_s(self, msg_id: int) -> float:
        """The stream's period now (0: not sent)."""
        return self._period.get(msg_id, 0.0)

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: ``interval_us`` > 0 sets the period, 0 restores the default,
        < 0 stops the stream. False for the heartbeat and for a message that is no stream."""
        if msg_id not in self._period or msg_id == HEARTBEAT:
            return False
        if interval_us == 0:
            period = self._default[msg_id]
        else:
            period = interval_us / 1e6 if interval_us > 0 else 0.0
        default = self._default[msg_id]
        if self._keep_faster and default > 0 and (period <= 0 or period > default):
            return True
        self._period[msg_id] = period
        return True

    def set_rate_hz(self, msg_id: int, hz: float) -> None:
        """REQUEST_DATA_STREAM's per-group rate for one of its streams (0: stop it)."""
        if msg_id in self._period and msg_id != HEARTBEAT:
            self.set_interval(msg_id, 1e6 / hz if hz > 0 else -1)

    def due(self, now: float, *, connecting: bool) -> list[int]:
        """The streams due at ``now``, each then booked for its next period. A stream that fell
        behind by a whole period restarts from ``now`` rather than sending a burst."""
        ripe: list[int] = []
        for msg_id, period in self._period.items():
            if period <= 0:
                continue
            due = self._due.get(msg_id, now)
            if now < due:
                continue
            step = period
            if msg_id == HEARTBEAT and connecting:
                step = min(period, CONNECTING_HEARTBEAT_S)
            self._due[msg_id] = due + step if now - due < step else now + step
            ripe.append(msg_id)
        for msg_id in [m for m, p in self._period.items() if p <= 0]:
            self._due.pop(msg_id, None)
        return ripe

    def next_due(self, default: float) -> float:
        """The `time.monotonic()` at which the next stream is due (``default`` when none is)."""
        return min(self._due.values(), default=default)


def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX (yaw, pitch, roll) radians → (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


Encoder = Callable[[TruePose, float], Any | None]
"""(true pose, now) → the message to send, or None to send nothing this time."""


class Telemetry:
    """Encodes the vehicle's messages from its true pose; times are `time.monotonic()`."""

    def __init__(
        self,
        mav: mav2.MAVLink,
        scenario: Scenario,
        faults: Faults,
        *,
        t0: float,
        gimbal: bool,
        gimbal_frame: Literal["earth", "vehicle"],
        mission_int: bool,
        gimbal_v1: bool = False,
    ) -> None:
        self._mav = mav
        self._scenario = scenario
        self._faults = faults
        self._t0 = t0
        self._gimbal = gimbal
        self._gimbal_frame = gimbal_frame
        self._mission_int = mission_int
        self._gimbal_v1 = gimbal_v1
        self.boot = t0
        """When the autopilot (last) booted: ``time_boot_ms`` counts from here."""
        self.custom_mode: int | None = None
        """HEARTBEAT ``custom_mode`` forced by a test; None: the scenario's (`MODES`)."""
        self._encoders: dict[int, Encoder] = {
            HEARTBEAT: self._heartbeat,
            mav2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            mav2.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mav2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            mav2.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            mav2.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mav2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            mav2.MAVLINK_MSG_ID_HOME_POSITION: lambda _p, _now: self.home(),
            mav2.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS: self._gimbal_manager_status,
            mav2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS: self._gimbal_device_attitude,
            mav2.MAVLINK_MSG_ID_MOUNT_ORIENTATION: self._mount_orientation,
            mav2.MAVLINK_MSG_ID_TERRAIN_REPORT: self._terrain_report,
            mav2.MAVLINK_MSG_ID_RC_CHANNELS: self._rc_channels,
        }

    def encode(self, msg_id: int, pose: TruePose, now: float) -> Any | None:
        """Stream ``msg_id`` at ``now``: the message, or None where a fault or the vehicle's
        make-up (no gimbal) sends nothing."""
        encoder = self._encoders.get(msg_id)
        return None if encoder is None else encoder(pose, now)

    def boot_ms(self, now: float) -> int:
        return max(0, int((now - self.boot) * 1000)) & 0xFFFFFFFF

    # ------------------------------------------------------------------ streams
    def _heartbeat(self, p: TruePose, now: float) -> Any | None:
        if self._faults.heartbeat_paused(now):
            return None
        flavour = self._scenario.autopilot
        unarmed, hover, survey = MODES[flavour]
        custom = (
            unarmed
            if not p.armed
            else (hover if self._scenario.flight.pattern == "hover" else survey)
        )
        if self.custom_mode is not None:
            custom = self.custom_mode
        base = mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if p.armed:
            base |= mav2.MAV_MODE_FLAG_SAFETY_ARMED
        autopilot = (
            mav2.MAV_AUTOPILOT_ARDUPILOTMEGA if flavour == "ardupilot" else mav2.MAV_AUTOPILOT_PX4
        )
        status = mav2.MAV_STATE_ACTIVE if p.armed else mav2.MAV_STATE_STANDBY
        return self._mav.heartbeat_encode(mav2.MAV_TYPE_QUADROTOR, autopilot, base, custom, status)

    def _global_position_int(self, p: TruePose, now: float) -> Any | None:
        if not self._faults.gps_ok(now):
            return None
        lat, lon = round(p.lat_deg * 1e7), round(p.lon_deg * 1e7)
        if self._faults.corrupted("position"):
            lat, lon = 950_000_000, 1_900_000_000  # 95°, 190°: impossible
        return self._mav.global_position_int_encode(
            self.boot_ms(now),
            lat,
            lon,
            int(p.alt_amsl_m * 1000),
            int(p.alt_rel_m * 1000),
            int(p.vn_m_s * 100),
            int(p.ve_m_s * 100),
            int(p.vd_m_s * 100),
            int(p.yaw_deg * 100) % 36000,
        )

    def _angles(self, p: TruePose) -> tuple[float, float, float, tuple[float, ...]]:
        """Roll, pitch, yaw (radians, yaw in ±π) and their quaternion, corrupted on demand."""
        r, pi, y = (math.radians(v) for v in (p.roll_deg, p.pitch_deg, p.yaw_deg))
        y = math.atan2(math.sin(y), math.cos(y))
        q: tuple[float, ...] = quat_from_euler(r, pi, y)
        bad = self._faults.bad_value("attitude")
        if bad is not None:
            r = pi = y = bad
            q = (bad, bad, bad, bad) if math.isfinite(bad) is False else (3.0, 0.0, 0.0, 0.0)
        return r, pi, y, q

    def _attitude(self, p: TruePose, now: float) -> Any:
        r, pi, y, _ = self._angles(p)
        return self._mav.attitude_encode(self.boot_ms(now), r, pi, y, 0.0, 0.0, 0.0)

    def _attitude_quaternion(self, p: TruePose, now: float) -> Any:
        *_, q = self._angles(p)
        return self._mav.attitude_quaternion_encode(self.boot_ms(now), *q, 0.0, 0.0, 0.0)

    def _gps_raw_int(self, p: TruePose, now: float) -> Any:
        gps_ok = self._faults.gps_ok(now)
        fix, sats = (3, 14) if gps_ok else (1, 0)
        return self._mav.gps_raw_int_encode(
            int((now - self._t0) * 1e6),
            fix,
            int(p.lat_deg * 1e7) if gps_ok else 0,
            int(p.lon_deg * 1e7) if gps_ok else 0,
            int(p.alt_amsl_m * 1000),
            80,
            120,
            int(math.hypot(p.vn_m_s, p.ve_m_s) * 100),
            int(p.yaw_deg * 100) % 36000,
            sats,
        )

    def _sys_status(self, p: TruePose, now: float) -> Any:
        sensors = 0x3FFFFFFF
        return self._mav.sys_status_encode(
            sensors, sensors, sensors, 150, 15800, 1200, 87, 0, 0, 0, 0, 0, 0
        )

    def _extended_sys_state(self, p: TruePose, now: float) -> Any:
        landed = mav2.MAV_LANDED_STATE_IN_AIR if p.in_air else mav2.MAV_LANDED_STATE_ON_GROUND
        return self._mav.extended_sys_state_encode(mav2.MAV_VTOL_STATE_UNDEFINED, landed)

    def home(self) -> Any:
        """HOME_POSITION: the scenario's origin."""
        o = self._scenario.origin
        return self._mav.home_position_encode(
            int(o.lat_deg * 1e7),
            int(o.lon_deg * 1e7),
            int(o.alt_amsl_m * 1000),
            0.0,
            0.0,
            0.0,
            (1.0, 0.0, 0.0, 0.0),
            0.0,
            0.0,
            0.0,
        )

    def _gimbal_manager_status(self, p: TruePose, now: float) -> Any | None:
        if not self._gimbal or self._gimbal_v1:
            return None
        return self._mav.gimbal_manager_status_encode(
            self.boot_ms(now), 0, GIMBAL_DEVICE_ID, 0, 0, 0, 0
        )

    def _gimbal_device_attitude(self, p: TruePose, now: float) -> Any | None:
        """Roll/pitch to the horizon; yaw in the earth frame (PX4-style) or relative to the
        heading (``gimbal_frame="vehicle"``, ArduPilot follow mode)."""
        if not self._gimbal or self._gimbal_v1:
            return None
        delta_yaw = math.radians(((p.gimbal_yaw_deg - p.yaw_deg + 180) % 360) - 180)
        earth = self._gimbal_frame == "earth"
        gq: tuple[float, ...] = quat_from_euler(
            math.radians(p.gimbal_roll_deg),
            math.radians(p.gimbal_pitch_deg),
            math.radians(p.gimbal_yaw_deg) if earth else delta_yaw,
        )
        bad = self._faults.bad_value("gimbal")
        if bad is not None:
            gq = (bad,) * 4 if not math.isfinite(bad) else (3.0, 0.0, 0.0, 0.0)
        return self._mav.gimbal_device_attitude_status_encode(
            0,
            0,
            self.boot_ms(now),
            mav2.GIMBAL_DEVICE_FLAGS_ROLL_LOCK
            | mav2.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
            | (mav2.GIMBAL_DEVICE_FLAGS_YAW_LOCK if earth else 0)
            | (
                mav2.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME
                if earth
                else mav2.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
            ),
            gq,
            0.0,
            0.0,
            0.0,
            0,
            delta_yaw,
            0.0,
            GIMBAL_DEVICE_ID,
        )

    def _mount_orientation(self, p: TruePose, now: float) -> Any | None:
        """Gimbal protocol v1 (``gimbal_v1``: PX4's old vmount): degrees, roll/pitch to the
        horizon, yaw from the nose, ``yaw_absolute`` from north."""
        if not (self._gimbal and self._gimbal_v1):
            return None
        delta_yaw = ((p.gimbal_yaw_deg - p.yaw_deg + 180) % 360) - 180
        return self._mav.mount_orientation_encode(
            self.boot_ms(now), p.gimbal_roll_deg, p.gimbal_pitch_deg, delta_yaw,
            p.gimbal_yaw_deg % 360,
        )  # fmt: skip

    def _terrain_report(self, p: TruePose, now: float) -> Any:
        """ArduPilot's terrain database: the ground is flat at home's altitude here, off by the
        test's ``terrain_offset_m`` (a wrong database, or a DEM that disagrees with it)."""
        ground = p.alt_amsl_m - p.alt_rel_m + self._faults.terrain_offset_m
        lat, lon = round(p.lat_deg * 1e7), round(p.lon_deg * 1e7)
        return self._mav.terrain_report_encode(lat, lon, 100, ground, p.alt_amsl_m - ground, 0, 504)

    def _rc_channels(self, _p: TruePose, now: float) -> Any:
        """The receiver's 18 channels: the test's ``rc_pwm`` (µs), 0 where a channel is absent
        (``chancount`` says how many the receiver has), RSSI 255 = unknown."""
        pwm = self._faults.rc_pwm
        count = max(pwm, default=0)
        values = [pwm.get(ch, 0) for ch in range(1, 19)]
        return self._mav.rc_channels_encode(self.boot_ms(now), count, *values, 255)

    # ------------------------------------------------------------------ on request
    def requested(self, msg_id: int, now: float) -> Any | None:
        """MAV_CMD_REQUEST_MESSAGE's answer, or None for a message this vehicle has not."""
        m = self._mav
        boot_ms = self.boot_ms(now)
        if msg_id == mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (
                CAPABILITIES
                if self._mission_int
                else CAPABILITIES & ~(mav2.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
            )
            return m.autopilot_version_encode(
                caps, 0x04050000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5A4D
            )
        if msg_id == mav2.MAVLINK_MSG_ID_HOME_POSITION:
            return self.home()
        v2 = self._gimbal and not self._gimbal_v1
        if msg_id == mav2.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION and v2:
            caps = (
                mav2.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS
                | mav2.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
                | mav2.GIMBAL_MANAGER_CAP_FLAGS_CAN_POINT_LOCATION_GLOBAL
            )
            return m.gimbal_manager_information_encode(
                boot_ms, caps, GIMBAL_DEVICE_ID, 0.0, 0.0, -math.pi / 2, 0.5, -math.pi, math.pi
            )
        if msg_id == mav2.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION and v2:
            return m.gimbal_device_information_encode(
                boot_ms,
                b"sitl",
                b"fake-gimbal",
                b"",
                1,
                1,
                0,
                0,
                0,
                0.0,
                0.0,
                -math.pi / 2,
                0.5,
                -math.pi,
                math.pi,
                GIMBAL_DEVICE_ID,
            )
        return None
