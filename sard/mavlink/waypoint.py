"""Where a person's waypoint goes in a mission, and which item stays current: the pure part.

A waypoint after the mission's terminal RTL/LAND is never flown, so it goes before the landing
sequence (the last DO_LAND_START, else the trailing run of RTL/LAND items). The vehicle must
go on to the item it was flying to: PX4 takes the item flagged ``current`` in an upload as its
new current item, so the upload flags the vehicle's current item, moved by one when the insert
is at or before it. Existing items are never removed, reordered or edited (their ``current``
flags aside). On ArduPilot an empty mission gets a home placeholder at seq 0 first, because
ArduPilot treats item 0 as home. Property-tested in tests/test_link_marking.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavsdk.plugins.mission_raw import MissionItem

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_VTOL_LAND = 85
MAV_CMD_DO_LAND_START = 189
TERMINAL = frozenset({MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_NAV_LAND, MAV_CMD_NAV_VTOL_LAND})
"""Commands that end a mission: nothing after them is flown."""
MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3


@dataclass(frozen=True, slots=True)
class Insertion:
    items: list[MissionItem]
    """The mission to upload, ``current`` flagged on exactly one item."""
    seq: int
    """The new waypoint's index."""
    current: int
    """The item the vehicle must fly to after the upload."""
    behind: bool
    """The waypoint lies behind the vehicle's current item: shown, not flown unless selected."""


def degE7(deg: float) -> int:  # noqa: N802  (MAVLink's unit name)
    return round(deg * 1e7)


def insert_index(items: list[MissionItem]) -> int:
    """Before the landing sequence: the last DO_LAND_START, else the trailing RTL/LAND run."""
    i = len(items)
    while i > 0 and items[i - 1].command in TERMINAL:
        i -= 1
    starts = [k for k, it in enumerate(items) if it.command == MAV_CMD_DO_LAND_START]
    return min(i, starts[-1]) if starts else i


def insert_waypoint(
    items: list[MissionItem],
    lat_deg: float,
    lon_deg: float,
    alt_rel_m: float,
    *,
    hold_s: float,
    current: int,
    home: tuple[float, float] | None = None,
) -> Insertion:
    """``items`` with a waypoint at (lat, lon, ``alt_rel_m`` above home) before the landing
    sequence; ``current`` is the vehicle's current item in ``items``. ``home`` (lat, lon): when
    given and ``items`` is empty, a home placeholder goes first (ArduPilot). Returns new
    objects; ``items`` is not modified."""
    out = [_copy(it) for it in items]
    if not out and home is not None:
        out.append(_waypoint(home[0], home[1], 0.0, 0.0, frame=MAV_FRAME_GLOBAL))
    at = insert_index(out)
    out.insert(at, _waypoint(lat_deg, lon_deg, alt_rel_m, hold_s))
    if not items:
        new_current, behind = at, False
    else:
        old = min(max(current, 0), len(items) - 1)
        behind = at <= old
        new_current = old + 1 if behind else old
    for i, it in enumerate(out):
        it.seq = i
        it.current = int(i == new_current)
    return Insertion(out, at, new_current, behind)


def same_mission(a: list[MissionItem], b: list[MissionItem]) -> bool:
    """Whether two downloads hold the same items (``current`` flags aside: the vehicle moves)."""
    return len(a) == len(b) and all(_key(x) == _key(y) for x, y in zip(a, b, strict=True))


def _key(it: MissionItem) -> tuple[object, ...]:
    floats = (it.param1, it.param2, it.param3, it.param4, it.z)
    return (
        it.frame, it.command, it.autocontinue, it.x, it.y, it.mission_type,
        *("nan" if math.isnan(v) else v for v in floats),
    )  # fmt: skip


def _waypoint(
    lat_deg: float, lon_deg: float, alt_m: float, hold_s: float, *, frame: int = 3
) -> MissionItem:
    return MissionItem(
        seq=0,
        frame=frame,
        command=MAV_CMD_NAV_WAYPOINT,
        current=0,
        autocontinue=1,
        param1=float(hold_s),
        param2=0.0,
        param3=0.0,
        param4=math.nan if frame == MAV_FRAME_GLOBAL_RELATIVE_ALT else 0.0,
        x=degE7(lat_deg),
        y=degE7(lon_deg),
        z=float(alt_m),
        mission_type=0,
    )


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
