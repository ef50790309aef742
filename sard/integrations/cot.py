"""Cursor-on-Target events for TAK (ATAK, WinTAK, iTAK, a TAK server), built with `pytak`.

Two kinds: a found person (`person_event`: the fused fix, its circular error, confidence, the
drone and the model — what the webhook alert carries) and the drone itself (`drone_event`).
Each is an XML CoT 2.0 event (every TAK client and server reads XML; TAK protocol v1 protobuf is
an encoding of the same). docs/integrations.md says which types and why.
"""

from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import UTC, datetime

import pytak

from sard.alerts.payload import DronePose, Fix, valid_position

CE90_PER_SIGMA = math.sqrt(2.0 * math.log(10.0))
"""2.146: the radius holding 90 % of a circular 2-D normal error, in units of its per-axis σ.
Applied to ``sigma_m`` (the 1-σ of the error ellipse's major axis) it holds at least 90 % of
any ellipse (exactly 90 % of a circle): TAK reads ``ce`` as CE90, and a searcher sent to a
circle that is too small loses more than one sent to a circle a little too large."""
UNKNOWN = pytak.DEFAULT_COT_VAL
"""CoT's "not known" for ``hae``, ``ce`` and ``le`` (9999999.0)."""
SPOT_MARKER = "b-m-p-s-m"
RED_ARGB = "-65536"
"""Opaque red (ARGB as a signed 32-bit integer, as ATAK writes it): the spot marker's colour."""
DRONE_STALE_PERIODS = 3
"""The drone's event is stale after this many of its periods unsent (at least 10 s)."""


@dataclass(frozen=True, slots=True)
class Person:
    """One confirmed, located person as the CoT event carries it (plain values)."""

    track_id: int
    fix: Fix
    confidence: float
    seen_at: float
    """The frame's capture time (Unix s)."""
    drone: DronePose | None
    model: str


def ce90_m(sigma_m: float) -> float:
    """The CoT ``ce`` of a fix of 1-σ ``sigma_m`` (m): CE90, see `CE90_PER_SIGMA`."""
    return CE90_PER_SIGMA * sigma_m


def person_uid(callsign: str, run: str, track_id: int) -> str:
    """Stable for a track within one run of the daemon, so each update moves its marker; a
    restarted daemon (new track ids) starts new markers instead of moving another's."""
    return f"{callsign}.person.{run}.{track_id}"


def drone_uid(callsign: str) -> str:
    return f"{callsign}.uav"


def _iso(t_s: float) -> str:
    return datetime.fromtimestamp(t_s, UTC).strftime(pytak.W3C_XML_DATETIME)


def _fmt(value: float, digits: int) -> str:
    return f"{value:.{digits}f}"


def person_event(
    person: Person,
    *,
    callsign: str,
    run: str,
    cot_type: str = SPOT_MARKER,
    stale_s: float = 600.0,
    now: float | None = None,
) -> bytes:
    """The person's marker: at the fused fix, ``ce`` = CE90 of its ``sigma_m``; ``hae``/``le``
    unknown (the fix is a horizontal one: TAK puts the marker on its own terrain)."""
    t = time.time() if now is None else now
    fix = person.fix
    if not valid_position(fix.lat, fix.lon):
        raise ValueError(f"not a WGS-84 position: lat={fix.lat!r}, lon={fix.lon!r}")
    sigma = fix.sigma_m if math.isfinite(fix.sigma_m) and fix.sigma_m >= 0 else None
    ce = UNKNOWN if sigma is None else _fmt(ce90_m(sigma), 1)
    point = pytak.cot_point(fix.lat, fix.lon, ce=ce, hae=UNKNOWN, le=UNKNOWN, precision=7)
    detail = pytak.cot_detail(flow_tag=False)
    label = f"{callsign} person {person.track_id}"
    ET.SubElement(detail, "contact", callsign=label)
    ET.SubElement(detail, "link", uid=drone_uid(callsign), relation="p-p", type="a-f-A")
    ET.SubElement(detail, "archive")  # a found person stays on the map after it goes stale
    if cot_type == SPOT_MARKER:
        ET.SubElement(detail, "color", argb=RED_ARGB)
        ET.SubElement(
            detail, "usericon", iconsetpath=f"COT_MAPPING_SPOTMAP/{SPOT_MARKER}/{RED_ARGB}"
        )
    pytak.add_remarks(detail, person_remarks(person, callsign), separator="; ")
    seen = _iso(person.seen_at)
    event = pytak.cot_event(
        uid=person_uid(callsign, run, person.track_id), cot_type=cot_type, how="m-g",
        point=point, detail=detail, extra_attrs={"time": _iso(t), "start": seen},
    )  # fmt: skip
    event.set("stale", _iso(t + stale_s))
    return bytes(pytak.serialize_cot(event))


def person_remarks(person: Person, callsign: str) -> list[str]:
    """What a TAK user reads on the marker: the same facts as the webhook alert."""
    fix, conf = person.fix, person.confidence
    parts = ["sard: person found"]
    if math.isfinite(conf):
        parts.append(f"confidence {round(100 * min(1.0, max(0.0, conf)))}%")
    if math.isfinite(fix.sigma_m):
        parts.append(f"sigma_m {fix.sigma_m:.1f} (1-sigma; ce {ce90_m(fix.sigma_m):.1f} m CE90)")
    if fix.terrain:
        parts.append(f"terrain {fix.terrain}")
    parts.append(f"seen {_iso(person.seen_at)}")
    parts.append(f"drone {callsign}")
    drone = person.drone
    if drone is not None and drone.rel_alt_m is not None and math.isfinite(drone.rel_alt_m):
        parts.append(f"drone height {drone.rel_alt_m:.0f} m above take-off")
    parts.append(f"track {person.track_id}")
    parts.append(f"model {person.model or 'unknown'}")
    return parts


def drone_event(
    drone: DronePose,
    *,
    callsign: str,
    cot_type: str = "a-f-A-M-F-Q",
    interval_s: float = 2.0,
    now: float | None = None,
) -> bytes:
    """The drone's position report (its callsign, heading); ``hae`` unknown: the autopilot
    gives AMSL, not height above the ellipsoid, so the heights go in the remarks."""
    if not valid_position(drone.lat, drone.lon):
        raise ValueError(f"not a WGS-84 position: lat={drone.lat!r}, lon={drone.lon!r}")
    t = time.time() if now is None else now
    point = pytak.cot_point(drone.lat, drone.lon, ce=UNKNOWN, hae=UNKNOWN, le=UNKNOWN, precision=7)
    detail = pytak.cot_detail(flow_tag=False)
    ET.SubElement(detail, "contact", callsign=callsign)
    heading = drone.heading_deg
    if heading is not None and math.isfinite(heading):
        ET.SubElement(detail, "track", course=_fmt(heading % 360.0, 1))
    heights = []
    if drone.rel_alt_m is not None and math.isfinite(drone.rel_alt_m):
        heights.append(f"{drone.rel_alt_m:.0f} m above take-off")
    if drone.alt_m is not None and math.isfinite(drone.alt_m):
        heights.append(f"{drone.alt_m:.0f} m AMSL")
    pytak.add_remarks(detail, [f"sard on {callsign}", *heights], separator="; ")
    event = pytak.cot_event(
        uid=drone_uid(callsign), cot_type=cot_type, how="m-g", point=point, detail=detail,
        extra_attrs={"time": _iso(t), "start": _iso(t)},
    )  # fmt: skip
    event.set("stale", _iso(t + max(10.0, DRONE_STALE_PERIODS * interval_s)))
    return bytes(pytak.serialize_cot(event))
