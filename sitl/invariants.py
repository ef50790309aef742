"""The invariant every SITL test checks at its end: what sard sent the autopilot was sane.

`check_outgoing(fake)` looks at everything the fake autopilot recorded from sard — STATUSTEXTs,
COMMAND_LONG/COMMAND_INT, uploaded mission items — and returns one line per violation:

- the sender is sard's identity: the vehicle's system id (the fake's ``system_id``) and sard's
  component (`SARD_COMPONENT`), never the autopilot's own ids or a ground station's;
- every coordinate is finite and in range: ``SAR PERSON <lat>,<lon>`` headlines (``SAR PERSON
  position unknown``: the ``drone <lat>,<lon>`` after it), ROI / reposition
  commands (COMMAND_INT x/y in degE7, COMMAND_LONG param5/6 in degrees) and global-frame mission
  items; (0, 0) is refused too (an unset position, never a real fix);
- commands are addressed to the autopilot (it only records those addressed to it or broadcast).

`assert_outgoing_ok(fake)` raises `AssertionError` listing every violation; e2e tests call it
last, while the fake is still open or just after.
"""

from __future__ import annotations

import math
import re
from typing import Any

from sitl.autopilot import FakeAutopilot

SARD_COMPONENT = 191
"""sard's default component id (MAV_COMP_ID_ONBOARD_COMPUTER); its system id is the vehicle's."""

_HEADLINE = re.compile(r"SAR PERSON (?P<lat>\S+?),(?P<lon>\S+?) ")
_UNLOCATED = re.compile(
    r"SAR PERSON position unknown \d+% *\|.*?(drone (?P<lat>\S+?),(?P<lon>\S+?)( |$)|drone "
    r"position unknown)"
)
"""A person confirmed without a fix: the drone's own position in the details, where known."""
_LOCATION_COMMANDS_INT = {195, 192}
"""MAV_CMD_DO_SET_ROI_LOCATION, MAV_CMD_DO_REPOSITION: x/y are lat/lon in degE7."""
_GLOBAL_FRAMES = {0, 3, 5, 6, 10, 11}
"""MAV_FRAME_GLOBAL(_RELATIVE_ALT)(_INT), _TERRAIN_ALT(_INT): mission x/y are lat/lon."""


def _bad_position(lat: float, lon: float) -> str | None:
    if not (math.isfinite(lat) and math.isfinite(lon)):
        return f"non-finite position {lat},{lon}"
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        return f"out-of-range position {lat},{lon}"
    if lat == 0.0 and lon == 0.0:
        return "position 0,0 (unset)"
    return None


def _bad_source(what: str, src: tuple[int, int], expected: tuple[int, int]) -> str | None:
    if tuple(src) != expected:
        return f"{what} from {src[0]}/{src[1]}, expected sard's {expected[0]}/{expected[1]}"
    return None


def check_outgoing(
    fake: FakeAutopilot, *, source: tuple[int, int] | None = None, autopilot_ids: bool = True
) -> list[str]:
    """Every violation of the outgoing-message invariant, as one line each (empty: all good).
    ``source``: sard's (system, component); default the vehicle's system and `SARD_COMPONENT`."""
    problems: list[str] = []
    source = (fake.system_id, SARD_COMPONENT) if source is None else source
    if autopilot_ids and source[0] != fake.system_id:
        problems.append(f"sard's system id {source[0]} is not the vehicle's {fake.system_id}")
    for st in fake.statustexts:
        where = f"STATUSTEXT {st.text!r}"
        if (p := _bad_source(where, st.source, source)) is not None:
            problems.append(p)
        if st.text.startswith("SAR PERSON"):
            m = _UNLOCATED.match(st.text) or _HEADLINE.match(st.text)
            if m is None:
                problems.append(f"{where}: no lat,lon in the headline")
                continue
            if m["lat"] is None:  # position unknown, and the drone's too
                continue
            try:
                lat, lon = float(m["lat"]), float(m["lon"])
            except ValueError:
                problems.append(f"{where}: unparsable lat,lon")
                continue
            if (p := _bad_position(lat, lon)) is not None:
                problems.append(f"{where}: {p}")
    for cmd in fake.commands:
        where = f"COMMAND_{cmd.kind.upper()} {cmd.command}"
        if (p := _bad_source(where, cmd.source, source)) is not None:
            problems.append(p)
        if not all(math.isfinite(x) or math.isnan(x) for x in cmd.params):
            problems.append(f"{where}: infinite parameter {cmd.params}")
        if cmd.command in _LOCATION_COMMANDS_INT:
            if cmd.kind == "int":
                lat, lon = cmd.params[4] / 1e7, cmd.params[5] / 1e7
            else:
                lat, lon = cmd.params[4], cmd.params[5]
            if (p := _bad_position(lat, lon)) is not None:
                problems.append(f"{where}: {p}")
    for n, upload in enumerate(fake.uploads):
        for item in upload:
            problems.extend(_bad_item(n, item))
    return problems


def _bad_item(upload: int, item: dict[str, Any]) -> list[str]:
    where = f"mission upload {upload} item {item.get('seq')}"
    out = []
    params = [item.get(k, 0) for k in ("param1", "param2", "param3", "param4", "z")]
    if not all(math.isfinite(float(x)) or math.isnan(float(x)) for x in params):
        out.append(f"{where}: infinite parameter {params}")
    if item.get("frame") in _GLOBAL_FRAMES and item.get("seq") != 0:  # seq 0 = home (ArduPilot)
        lat, lon = float(item.get("x", 0)) / 1e7, float(item.get("y", 0)) / 1e7
        if (p := _bad_position(lat, lon)) is not None:
            out.append(f"{where}: {p}")
    return out


def assert_outgoing_ok(fake: FakeAutopilot, **kwargs: Any) -> None:
    """`check_outgoing` as an assertion that lists every violation."""
    problems = check_outgoing(fake, **kwargs)
    assert not problems, "sard sent bad MAVLink:\n" + "\n".join(problems)
