"""Target marking on the autopilot: an ROI command, or a waypoint appended to the mission.

- ``roi``: ``MAV_CMD_DO_SET_ROI_LOCATION`` (195) as COMMAND_INT (lat/lon as degE7 integers, so no
  float32 rounding of the fix) through MAVSDK's ``MavlinkDirect.send_command``, which retransmits
  until the final COMMAND_ACK; the ack's ``result`` must be MAV_RESULT_ACCEPTED.
- ``waypoint``: download the current mission with ``MissionRaw``, append one ``NAV_WAYPOINT``
  (hold ``waypoint_hold_s``) at the fix and the vehicle's current relative altitude, upload the
  whole list. Never uploads when the download failed; never removes, reorders or edits existing
  items (exception: when no item is flagged current, the first gets ``current=1``, which MAVSDK
  requires — it changes no item's position or content). On ArduPilot an empty mission gets a
  home placeholder at seq 0 first, because ArduPilot treats item 0 as home.

`append_waypoint` is the pure part, property-tested; the coroutines report a `MarkOutcome`
instead of raising, so a failed mark never takes the reporter down.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from mavsdk.asyncio import Autopilot, MavsdkError
from mavsdk.asyncio.plugins.mavlink_direct.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw.mission_raw import MissionRawAsync
from mavsdk.plugins.mavlink_direct import MavlinkMessage
from mavsdk.plugins.mission_raw import MissionItem, MissionRawError

from sard.telemetry.hub import TelemetryHub
from sard.telemetry.state import LinkDown

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_DO_SET_ROI_LOCATION = 195
MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_RESULT_ACCEPTED = 0
MAV_RESULT = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}


@dataclass(frozen=True, slots=True)
class MarkOutcome:
    mode: str
    ok: bool
    detail: str
    """One line: what was done, or why nothing was."""
    seq: int | None = None
    """Waypoint mode: the appended item's index."""


def degE7(deg: float) -> int:  # noqa: N802  (MAVLink's unit name)
    return round(deg * 1e7)


def append_waypoint(
    items: list[MissionItem],
    lat_deg: float,
    lon_deg: float,
    alt_rel_m: float,
    *,
    hold_s: float,
    home: tuple[float, float] | None = None,
) -> list[MissionItem]:
    """``items`` unchanged and in order, plus a waypoint at the end (see the module doc).

    ``home`` (lat, lon): when given and ``items`` is empty, a home placeholder goes first
    (ArduPilot). Returns new objects; ``items`` is not modified.
    """
    out = [_copy(it) for it in items]
    if not out and home is not None:
        out.append(
            MissionItem(
                seq=0,
                frame=MAV_FRAME_GLOBAL,
                command=MAV_CMD_NAV_WAYPOINT,
                current=0,
                autocontinue=1,
                x=degE7(home[0]),
                y=degE7(home[1]),
                z=0.0,
                mission_type=0,
            )
        )
    out.append(
        MissionItem(
            seq=len(out),
            frame=MAV_FRAME_GLOBAL_RELATIVE_ALT,
            command=MAV_CMD_NAV_WAYPOINT,
            current=0,
            autocontinue=1,
            param1=float(hold_s),
            param2=0.0,
            param3=0.0,
            param4=math.nan,
            x=degE7(lat_deg),
            y=degE7(lon_deg),
            z=float(alt_rel_m),
            mission_type=0,
        )
    )
    if not any(it.current for it in out):
        out[0].current = 1
    for i, it in enumerate(out):
        it.seq = i
    return out


def _copy(it: MissionItem) -> MissionItem:
    return MissionItem(
        seq=it.seq,
        frame=it.frame,
        command=it.command,
        current=it.current,
        autocontinue=it.autocontinue,
        param1=it.param1,
        param2=it.param2,
        param3=it.param3,
        param4=it.param4,
        x=it.x,
        y=it.y,
        z=it.z,
        mission_type=it.mission_type,
    )


async def mark_roi(
    hub: TelemetryHub,
    direct: MavlinkDirectAsync,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
) -> MarkOutcome:
    """Point the vehicle/camera at the fix (``alt_m`` above home).

    No timeout of ours: MAVSDK retransmits the command and gives up by itself, and a call we
    stopped waiting for could still take effect after we reported a failure.
    """
    try:
        target = await hub.system.get_system_id()
        fields = {
            "target_system": target,
            "target_component": 1,
            "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
            "command": MAV_CMD_DO_SET_ROI_LOCATION,
            "current": 0,
            "autocontinue": 0,
            "param1": 0.0,
            "param2": 0.0,
            "param3": 0.0,
            "param4": 0.0,
            "x": degE7(lat_deg),
            "y": degE7(lon_deg),
            "z": float(alt_m),
        }
        cmd = MavlinkMessage(
            message_name="COMMAND_INT",
            system_id=0,
            component_id=0,
            target_system_id=target,
            target_component_id=1,
            fields_json=json.dumps(fields),
        )
        ack = await hub.call(lambda: direct.send_command(cmd))
    except LinkDown as err:
        return MarkOutcome("roi", False, str(err))
    except (MavsdkError, RuntimeError) as err:
        return MarkOutcome("roi", False, f"ROI command failed: {err}")
    try:
        result = int(json.loads(ack.fields_json)["result"])
    except (ValueError, KeyError, TypeError) as err:
        return MarkOutcome("roi", False, f"unreadable COMMAND_ACK: {err}")
    if result != MAV_RESULT_ACCEPTED:
        return MarkOutcome("roi", False, f"ROI {MAV_RESULT.get(result, str(result))}")
    return MarkOutcome("roi", True, "ROI set")


async def mark_waypoint(
    hub: TelemetryHub,
    mission: MissionRawAsync,
    lat_deg: float,
    lon_deg: float,
    *,
    hold_s: float,
) -> MarkOutcome:
    """Append a waypoint at the fix to the autopilot's mission (see the module doc).

    Bounded by MAVSDK's own mission-transfer retries and timeouts, not by ours (see `mark_roi`).
    """
    position = hub.latest_position()
    if position is None:
        return MarkOutcome("waypoint", False, "no vehicle position yet; mission untouched")
    try:
        items = await hub.call(mission.download_mission)
    except MissionRawError as err:
        return MarkOutcome("waypoint", False, f"download {err.result.name}; mission untouched")
    except (LinkDown, RuntimeError) as err:
        return MarkOutcome("waypoint", False, f"download failed: {err}; mission untouched")
    try:
        home = None
        state = hub.state()
        if state.home is not None and await hub.system.autopilot_type() == Autopilot.ARDUPILOT:
            home = (state.home[0], state.home[1])
        new = append_waypoint(
            list(items), lat_deg, lon_deg, position.alt_rel_m, hold_s=hold_s, home=home
        )
        await hub.call(lambda: mission.upload_mission(new))
    except MissionRawError as err:
        return MarkOutcome("waypoint", False, f"upload {err.result.name}")
    except (LinkDown, RuntimeError) as err:
        return MarkOutcome("waypoint", False, f"upload failed: {err}")
    seq = len(new) - 1
    return MarkOutcome("waypoint", True, f"waypoint {seq} appended after {len(items)} items", seq)
