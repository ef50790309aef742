"""Target marking on the autopilot: an ROI command, or a waypoint inserted into the mission.

- ``roi``: ``MAV_CMD_DO_SET_ROI_LOCATION`` (195) as COMMAND_INT (lat/lon as degE7 integers, so no
  float32 rounding of the fix; z the target's altitude above home, frame GLOBAL_RELATIVE_ALT)
  through MAVSDK's ``MavlinkDirect.send_command``, which retransmits until the final
  COMMAND_ACK; the ack's ``result`` must be MAV_RESULT_ACCEPTED. `clear_roi` sends
  ``MAV_CMD_DO_SET_ROI_NONE`` (197): on Copter in an auto mode an ROI yaws the vehicle (a mount
  without pan) and stays for the rest of the flight, PX4 yaws in Mission mode too.
- ``waypoint``: ask for the vehicle's current item (MISSION_CURRENT), download the mission with
  ``MissionRaw``, insert one ``NAV_WAYPOINT`` (`sard.mavlink.waypoint`), download again and
  compare, upload, then make sure the vehicle still flies to the item it flew to. Never uploads
  when a download failed or when the mission changed meanwhile (a ground station's upload on
  another link: two downloads differ; one on this link: MAVSDK's ``mission_changed``): that
  aborts the mark, the ground station's mission stays.

The coroutines report a `MarkOutcome` instead of raising, so a failed mark never takes the
reporter down.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from dataclasses import dataclass
from typing import Any

from mavsdk.asyncio import Autopilot, MavsdkError
from mavsdk.asyncio.plugins.mavlink_direct.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw.mission_raw import MissionRawAsync
from mavsdk.plugins.mavlink_direct import MavlinkMessage
from mavsdk.plugins.mission_raw import MissionItem, MissionRawError

from sard.mavlink.waypoint import (
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    degE7,
    insert_waypoint,
    same_mission,
)
from sard.telemetry.hub import TelemetryHub
from sard.telemetry.state import LinkDown

MAV_CMD_DO_SET_ROI_LOCATION = 195
MAV_CMD_DO_SET_ROI_NONE = 197
MAV_CMD_REQUEST_MESSAGE = 512
MAVLINK_MSG_ID_MISSION_CURRENT = 42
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
CURRENT_WAIT_S = 2.0
"""How long to wait for a MISSION_CURRENT once asked for one."""

__all__ = ["MAV_CMD_DO_SET_ROI_LOCATION", "MAV_CMD_DO_SET_ROI_NONE", "MarkOutcome", "degE7"]


@dataclass(frozen=True, slots=True)
class MarkOutcome:
    mode: str
    ok: bool
    detail: str
    """One line: what was done, or why nothing was."""
    seq: int | None = None
    """Waypoint mode: the inserted item's index."""
    reason: str | None = None
    """Why nothing was done, for the metrics: a refusal (``switch_off``, ``rc_switch``,
    ``disarmed``, ``mode``) or ``mission_changed`` (aborted); None for an outcome of the
    transfer itself."""


async def _command(
    hub: TelemetryHub, direct: MavlinkDirectAsync, kind: str, fields: dict[str, Any]
) -> int:
    """Send COMMAND_INT/COMMAND_LONG to the autopilot; the final COMMAND_ACK's result."""
    target = await hub.system.get_system_id()
    fields = {"target_system": target, "target_component": 1, **fields}
    cmd = MavlinkMessage(
        message_name=kind,
        system_id=0,
        component_id=0,
        target_system_id=target,
        target_component_id=1,
        fields_json=json.dumps(fields),
    )
    ack = await hub.call(lambda: direct.send_command(cmd))
    return int(json.loads(ack.fields_json)["result"])


def _long(command: int, *params: float) -> dict[str, Any]:
    p = [*params, *[0.0] * (7 - len(params))]
    return {"command": command, "confirmation": 0, **{f"param{i + 1}": v for i, v in enumerate(p)}}


async def mark_roi(
    hub: TelemetryHub,
    direct: MavlinkDirectAsync,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
) -> MarkOutcome:
    """Point the vehicle/camera at the fix, ``alt_m`` above home (the target's altitude).

    No timeout of ours: MAVSDK retransmits the command and gives up by itself, and a call we
    stopped waiting for could still take effect after we reported a failure.
    """
    fields = {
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
    return await _roi(hub, direct, "COMMAND_INT", fields, done=f"ROI set at {alt_m:.1f} m")


async def clear_roi(hub: TelemetryHub, direct: MavlinkDirectAsync) -> MarkOutcome:
    """``MAV_CMD_DO_SET_ROI_NONE``: the vehicle and mount go back to their own heading."""
    fields = _long(MAV_CMD_DO_SET_ROI_NONE)
    return await _roi(hub, direct, "COMMAND_LONG", fields, done="ROI cleared")


async def _roi(
    hub: TelemetryHub, direct: MavlinkDirectAsync, kind: str, fields: dict[str, Any], *, done: str
) -> MarkOutcome:
    mode = "roi"
    try:
        result = await _command(hub, direct, kind, fields)
    except LinkDown as err:
        return MarkOutcome(mode, False, str(err))
    except (MavsdkError, RuntimeError) as err:
        return MarkOutcome(mode, False, f"ROI command failed: {err}")
    except (ValueError, KeyError, TypeError) as err:
        return MarkOutcome(mode, False, f"unreadable COMMAND_ACK: {err}")
    if result != MAV_RESULT_ACCEPTED:
        return MarkOutcome(mode, False, f"ROI {MAV_RESULT.get(result, str(result))}")
    return MarkOutcome(mode, True, done)


async def current_item(hub: TelemetryHub, direct: MavlinkDirectAsync) -> int | None:
    """The vehicle's current mission item: the next MISSION_CURRENT, asked for at once
    (MAVSDK's ``mission_progress`` reads 0 before any has come); None when the autopilot tells
    nothing within `CURRENT_WAIT_S`."""
    messages = direct.subscribe_message("MISSION_CURRENT")
    first = asyncio.ensure_future(anext(messages))
    try:
        await asyncio.sleep(0)  # the subscription is in place before the request goes
        with contextlib.suppress(LinkDown, MavsdkError, RuntimeError, ValueError, KeyError):
            ask = _long(MAV_CMD_REQUEST_MESSAGE, MAVLINK_MSG_ID_MISSION_CURRENT)
            await _command(hub, direct, "COMMAND_LONG", ask)
        done, _ = await asyncio.wait({first}, timeout=CURRENT_WAIT_S)
        if not done:
            return None
        return int(json.loads(first.result().fields_json)["seq"])
    finally:
        first.cancel()
        with contextlib.suppress(asyncio.CancelledError, StopAsyncIteration):
            await first
        await messages.aclose()


class _ChangeWatch:
    """MAVSDK's ``mission_changed`` (an accepted MISSION_ACK seen on our link) while open."""

    def __init__(self, mission: MissionRawAsync) -> None:
        self.changed = False
        self._mission = mission
        self._task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> _ChangeWatch:
        self._task = asyncio.create_task(self._watch(), name="mission changed")
        await asyncio.sleep(0)  # subscribed before the first transfer starts
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    async def _watch(self) -> None:
        async with contextlib.aclosing(self._mission.subscribe_mission_changed()) as changes:
            async for _ in changes:
                self.changed = True


async def mark_waypoint(
    hub: TelemetryHub,
    mission: MissionRawAsync,
    direct: MavlinkDirectAsync,
    target: tuple[float, float, float],
    *,
    height_m: float,
    hold_s: float,
) -> MarkOutcome:
    """Insert a waypoint ``height_m`` above the ``target`` (lat, lon, its ground in m above
    home) into the autopilot's mission (see the module doc).

    Bounded by MAVSDK's own mission-transfer retries and timeouts, not by ours (see `mark_roi`).
    """
    lat_deg, lon_deg, alt_m = target
    untouched = "mission untouched"
    try:
        current = await current_item(hub, direct)
    except (LinkDown, MavsdkError, RuntimeError, ValueError, KeyError, TypeError) as err:
        return MarkOutcome("waypoint", False, f"no current item: {err}; {untouched}")
    async with _ChangeWatch(mission) as watch:
        items = await _download(hub, mission)
        if isinstance(items, str):
            return MarkOutcome("waypoint", False, f"download {items}; {untouched}")
        if current is None:
            flagged = [i for i, it in enumerate(items) if it.current]
            if items and len(flagged) != 1:
                return MarkOutcome(
                    "waypoint", False, f"the vehicle's current item is unknown; {untouched}"
                )
            current = flagged[0] if flagged else 0
        try:
            home = None
            state = hub.state()
            if state.home is not None and await hub.system.autopilot_type() == Autopilot.ARDUPILOT:
                home = (state.home[0], state.home[1])
        except (LinkDown, MavsdkError, RuntimeError) as err:
            return MarkOutcome("waypoint", False, f"{err}; {untouched}")
        new = insert_waypoint(
            list(items), lat_deg, lon_deg, alt_m + height_m, hold_s=hold_s, current=current,
            home=home,
        )  # fmt: skip
        again = await _download(hub, mission)
        if isinstance(again, str):
            return MarkOutcome("waypoint", False, f"second download {again}; {untouched}")
        if watch.changed or not same_mission(items, again):
            return MarkOutcome(
                "waypoint",
                False,
                f"the mission changed at the autopilot during the transfer; {untouched}",
                reason="mission_changed",
            )
    try:
        await hub.call(lambda: mission.upload_mission(new.items))
    except MissionRawError as err:
        return MarkOutcome("waypoint", False, f"upload {err.result.name}")
    except (LinkDown, RuntimeError) as err:
        return MarkOutcome("waypoint", False, f"upload failed: {err}")
    kept = await _keep_current(hub, mission, direct, new.current)
    where = f"waypoint {new.seq} inserted into {len(items)} items, current item {new.current}"
    if new.behind:
        where += " (behind the current item: flown only if selected)"
    if not kept:
        where += "; CURRENT ITEM NOT SET"
    return MarkOutcome("waypoint", True, where, new.seq)


async def _download(hub: TelemetryHub, mission: MissionRawAsync) -> list[MissionItem] | str:
    """The mission, or why not."""
    try:
        items: list[MissionItem] = list(await hub.call(mission.download_mission))
    except MissionRawError as err:
        return str(err.result.name)
    except (LinkDown, RuntimeError) as err:
        return f"failed: {err}"
    return items


async def _keep_current(
    hub: TelemetryHub, mission: MissionRawAsync, direct: MavlinkDirectAsync, want: int
) -> bool:
    """After the upload: the vehicle's current item is ``want``, or is set to it (an autopilot
    that keeps its index, ArduPilot, would now fly to the item before). False if that failed."""
    try:
        now = await current_item(hub, direct)
        if now == want:
            return True
        await hub.call(lambda: mission.set_current_mission_item(want))
    except (LinkDown, MavsdkError, RuntimeError, ValueError, KeyError, TypeError):
        return False
    return True
