"""`[telemetry]` and `[mavlink]`: the autopilot link in, and messages out."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import (
    Field,
    ModelWrapValidatorHandler,
    PrivateAttr,
    field_validator,
    model_validator,
)

from sard.config.base import Section
from sard.config.linkurl import read_link_url

FlightModeName = Literal[
    "READY", "TAKEOFF", "HOLD", "MISSION", "RETURN_TO_LAUNCH", "LAND", "OFFBOARD", "FOLLOW_ME",
    "MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED", "RATTITUDE",
]  # fmt: skip
"""MAVSDK's `FlightMode` names (what the hub reports as ``flight_mode``)."""


def _default_mark_modes() -> list[FlightModeName]:
    return ["MISSION", "HOLD", "OFFBOARD"]


class TelemetryConfig(Section):
    """How sard connects to the autopilot (MAVSDK 4) and when a pose is too old to use."""

    connect: str = Field(
        "udpin://127.0.0.1:14540",
        min_length=1,
        max_length=512,
        description="MAVSDK connection URL: `udpin://HOST:PORT`, `serial:///dev/ttyACM0:921600`, "
        "`serial_flowcontrol:///dev/ttyTHS1:921600` (RTS/CTS)… MAVProxy's spellings are read as "
        "these, with a note (`udp:HOST:PORT` listens = `udpin://`, `tcp:` = `tcpout://`, "
        "`/dev/ttyAMA0,921600`; docs/link.md).",
    )
    component_id: int = Field(
        191,
        ge=1,
        le=255,
        description="sard's MAVLink component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER). Its "
        "system id is always the autopilot's, from the autopilot's first HEARTBEAT.",
    )
    _connect_note: str | None = PrivateAttr(None)
    connect_timeout_s: float = Field(
        10.0, gt=0, le=600, description="Wait this long for the first autopilot heartbeat."
    )
    staleness_s: float = Field(
        0.5, gt=0, le=10, description="Refuse a pose whose nearest sample is older than this (s)."
    )
    attitude_rate_hz: float = Field(
        20.0, gt=0, le=200, description="Requested ATTITUDE_QUATERNION rate (Hz)."
    )
    buffer_s: float = Field(10.0, gt=0, le=600, description="Seconds of telemetry history kept.")

    @model_validator(mode="wrap")
    @classmethod
    def _mavsdk_url(cls, data: Any, handler: ModelWrapValidatorHandler[TelemetryConfig]) -> Any:
        """A MAVProxy spelling becomes the MAVSDK URL; the note saying so is kept for preflight
        (`connect_note`), which prints it where `sard check` and `sard run` print warnings."""
        note = None
        if isinstance(data, dict) and isinstance(data.get("connect"), str):
            try:
                url, note = read_link_url(data["connect"].strip())
            except ValueError:
                pass  # the field validator reports it, with its dotted path
            else:
                data = {**data, "connect": url}
        config = handler(data)
        config._connect_note = note
        return config

    @field_validator("connect")
    @classmethod
    def _known_scheme(cls, url: str) -> str:
        return read_link_url(url)[0]

    @property
    def connect_note(self) -> str | None:
        """What a MAVProxy/pymavlink spelling of `connect` was read as (None: MAVSDK's own)."""
        return self._connect_note

    position_rate_hz: float = Field(
        10.0, gt=0, le=200, description="Requested GLOBAL_POSITION_INT rate (Hz)."
    )
    gps_staleness_s: float = Field(
        3.0, gt=0, le=60, description="Refuse a pose when the last GPS fix report is older (s)."
    )
    min_fix_type: int = Field(
        3, ge=0, le=6, description="Least GPS fix type a pose may use (3 = 3D, 6 = RTK fixed)."
    )
    require_gimbal: bool = Field(
        True,
        description='On a gimbal (`camera.mount = "gimbal"`): refuse a pose without gimbal '
        'attitude. A hard-mounted camera is `camera.mount = "fixed"`, which needs none.',
    )
    timestamps: Literal["autopilot", "arrival"] = Field(
        "autopilot",
        description="Time of a pose sample: `autopilot` = its own `time_boot_ms` mapped to the "
        "companion's clock (least-delay offset, `sard.telemetry.clock`), `arrival` = when it "
        "reached sard (late by the link's delay and jitter).",
    )
    gimbal_id: int | None = Field(
        None,
        ge=1,
        le=255,
        description="Gimbal to use: GIMBAL_DEVICE_ATTITUDE_STATUS's `gimbal_device_id` (1–6, "
        "a gimbal the autopilot drives) or the component id of a MAVLink gimbal that reports "
        "id 0; unset = the first seen.",
    )
    measure_loss: bool = Field(
        True,
        description="Count MAVLink packet loss and duplicates from sequence numbers (health "
        "and `/metrics`). sard owns every link's socket or stream (UDP, TCP, serial) and reads "
        "every frame before MAVSDK does.",
    )


Severity = Literal["emergency", "alert", "critical", "error", "warning", "notice", "info"]


class MavlinkConfig(Section):
    """What sard tells the autopilot and ground station about a confirmed person."""

    mark: Literal["none", "roi", "waypoint"] = Field(
        "none",
        description="Besides STATUSTEXT: set an ROI or insert a waypoint at the fix (only while "
        "armed, in a `mark_modes` mode, with the operator's `SARD_MARK` parameter at 1).",
    )
    mark_enabled: bool = Field(
        False,
        description="`SARD_MARK` at start-up: the operator's marking switch, a parameter of "
        "sard's MAVLink component that a ground station sets (docs/link.md). Off: nothing is "
        "marked until the operator sets it to 1.",
    )
    mark_rc_channel: int | None = Field(
        None,
        ge=1,
        le=18,
        description="An RC channel (a switch on the pilot's transmitter) that must read at "
        "least `mark_rc_min_pwm` for sard to mark, besides `SARD_MARK`; RC_CHANNELS is asked for "
        "at 2 Hz. Unset: no RC condition. A stale or missing report refuses marking.",
    )
    mark_rc_min_pwm: int = Field(
        1700,
        ge=900,
        le=2100,
        description="The pulse width (µs) at or above which `mark_rc_channel` allows marking "
        "(a two- or three-position switch reads ~1000 / 1500 / 2000).",
    )

    @property
    def rc_switch(self) -> int | None:
        """The RC channel that gates marking, where marking is on at all (None: no switch acts;
        the hub asks for RC_CHANNELS only then)."""
        return None if self.mark == "none" else self.mark_rc_channel

    mark_modes: list[FlightModeName] = Field(
        default_factory=_default_mark_modes,
        max_length=16,
        description="Flight modes (MAVSDK's names) in which sard may mark: MISSION (ArduPilot "
        "AUTO, PX4 Mission), HOLD (ArduPilot LOITER, PX4 Hold), OFFBOARD (ArduPilot GUIDED, "
        "PX4 Offboard).",
    )
    mark_roi_clear_s: float = Field(
        60.0,
        ge=0,
        le=3600,
        description="Clear the ROI (MAV_CMD_DO_SET_ROI_NONE) this long after it was set (s); "
        "0 = never.",
    )
    waypoint_height_m: float = Field(
        20.0,
        ge=2,
        le=500,
        description="Height of the inserted waypoint above the target's ground (m).",
    )
    statustext_interval_s: float = Field(
        10.0, ge=0, le=3600, description="Minimum seconds between STATUSTEXTs about one target."
    )
    statustext_global_interval_s: float = Field(
        2.0,
        ge=0,
        le=600,
        description="Minimum seconds between any two person STATUSTEXTs, whichever target (0 = "
        "off): many tracks must not bury the autopilot's own messages at the ground station.",
    )
    severity: Severity = Field(
        "warning",
        description="STATUSTEXT severity of the first report of a person (MAVProxy and QGC "
        "show ALERT and CRITICAL like a failsafe: keep those for the autopilot).",
    )
    update_severity: Severity = Field(
        "notice", description="STATUSTEXT severity of later reports of the same person."
    )
    waypoint_hold_s: float = Field(
        30.0, ge=0, le=3600, description="Hold time (s) of the waypoint inserted at a fix."
    )
    command_timeout_s: float = Field(
        5.0, gt=0, le=60, description="Stop waiting for a STATUSTEXT send after (s)."
    )
    computer_status_interval_s: float = Field(
        1.0,
        ge=0,
        le=60,
        description="Send ONBOARD_COMPUTER_STATUS (uptime, CPU, RAM, temperatures) every this "
        "many seconds, at least 1 (0 = never).",
    )
    named_value_interval_s: float = Field(
        5.0,
        ge=0,
        le=600,
        description="Send NAMED_VALUE_INT `SARD_PERS` (persons confirmed) and NAMED_VALUE_FLOAT "
        "`SARD_FPS` (frames per second) every this many seconds, at least 1 (0 = never).",
    )

    @field_validator("computer_status_interval_s", "named_value_interval_s")
    @classmethod
    def _at_most_1_hz(cls, interval_s: float) -> float:
        if 0 < interval_s < 1:
            raise ValueError("at most once a second: 0 (never) or ≥ 1")
        return interval_s
