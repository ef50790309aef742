"""How the fake autopilot decides what to stream: one profile per kind of real autopilot.

A companion computer meets three kinds of autopilot, and sard must get a pose from each:

- ``lab``: everything streams from boot (the fake's first behaviour; a bench autopilot set up by
  hand with ``SRn_*`` rates).
- ``ardupilot``: stock ArduPilot on a companion port (``SRn_*`` = 0) streams nothing but
  HEARTBEAT until asked. It honours MAV_CMD_SET_MESSAGE_INTERVAL per message and
  REQUEST_DATA_STREAM per stream group (`ARDUPILOT_GROUPS`); a REQUEST_DATA_STREAM sets every
  message of its group to the group's rate, undoing earlier per-message intervals, as
  ArduPilot's ``GCS_MAVLINK::handle_request_data_stream`` does.
- ``px4-onboard``: PX4's ``mavlink start -m onboard`` streams its own fast set from boot (50 Hz
  attitude) and, here, keeps each stream at least that fast: a request to slow one is acked and
  ignored, so a test sees whether sard tried to lower a rate other consumers rely on.
"""

from __future__ import annotations

from typing import Literal, cast, get_args

from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl.scenario import Flavour

Profile = Literal["lab", "ardupilot", "px4-onboard"]
PROFILES: tuple[str, ...] = get_args(Profile)

_M = mav2
ARDUPILOT_GROUPS: dict[int, tuple[int, ...]] = {
    _M.MAV_DATA_STREAM_EXTENDED_STATUS: (
        _M.MAVLINK_MSG_ID_SYS_STATUS,
        _M.MAVLINK_MSG_ID_GPS_RAW_INT,
        _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    ),
    _M.MAV_DATA_STREAM_POSITION: (_M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,),
    _M.MAV_DATA_STREAM_EXTRA1: (_M.MAVLINK_MSG_ID_ATTITUDE,),
    _M.MAV_DATA_STREAM_EXTRA3: (
        _M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS,
        _M.MAVLINK_MSG_ID_TERRAIN_REPORT,
    ),
    _M.MAV_DATA_STREAM_RC_CHANNELS: (_M.MAVLINK_MSG_ID_RC_CHANNELS,),
}
"""REQUEST_DATA_STREAM group → the fake's streams in it, after ArduCopter's ``STREAM_*_msgs``
(the groups hold more messages there: MEMINFO, AHRS, VFR_HUD… which the fake does not send).
ATTITUDE_QUATERNION, HOME_POSITION and GIMBAL_MANAGER_STATUS are in no group: only a
SET_MESSAGE_INTERVAL (or REQUEST_MESSAGE) brings them."""

PX4_ONBOARD_HZ: dict[int, float] = {
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    _M.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    _M.MAVLINK_MSG_ID_GPS_RAW_INT: 10.0,
    _M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    _M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    _M.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS: 5.0,
    _M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS: 20.0,
}
"""PX4's onboard mode (``mavlink_main.cpp``, MAVLINK_MODE_ONBOARD), rounded: fast attitude and
position for an offboard controller."""


def boot_rates_hz(profile: Profile, lab_rates: dict[int, float]) -> dict[int, float]:
    """Each stream's rate from boot in ``profile``; ``lab_rates`` is the flavour's lab table."""
    heartbeat = mav2.MAVLINK_MSG_ID_HEARTBEAT
    if profile == "lab":
        return dict(lab_rates)
    if profile == "ardupilot":
        return {msg_id: (lab_rates[msg_id] if msg_id == heartbeat else 0.0) for msg_id in lab_rates}
    return {msg_id: PX4_ONBOARD_HZ.get(msg_id, hz) for msg_id, hz in lab_rates.items()}


def realistic_profile(flavour: Flavour) -> Profile:
    """The profile a stock autopilot of ``flavour`` behaves like on a companion port: what the
    demo and the e2e tests fly by default."""
    return "ardupilot" if flavour == "ardupilot" else "px4-onboard"


def check_profile(profile: str, flavour: Flavour) -> Profile:
    """``profile`` as a `Profile`; ValueError for an unknown one or a mismatched flavour."""
    if profile not in PROFILES:
        raise ValueError(f"profile {profile!r}: one of {', '.join(PROFILES)}")
    if profile == "px4-onboard" and flavour != "px4":
        raise ValueError("profile px4-onboard needs a scenario with autopilot = 'px4'")
    if profile == "ardupilot" and flavour != "ardupilot":
        raise ValueError("profile ardupilot needs a scenario with autopilot = 'ardupilot'")
    return cast(Profile, profile)
