"""What `sard fleet` has heard: the latest sighting per (vehicle, track) and each vehicle's
status, from messages checked like any outside input (bounded size, the schema's fields and
ranges; a bad message is counted and logged, never raised)."""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from typing import Any

import structlog

from sard.config.mqtt import VEHICLE_ID
from sard.fleet.merge import DEFAULT_GATE, FleetSighting, Person, merge

log = structlog.get_logger("sard.fleet")

MAX_PAYLOAD = 64 * 1024
"""A person message is ~1 KB; anything far larger is not one."""
MAX_SIGHTINGS = 10_000
"""(vehicle, track) pairs kept; beyond, the least recently heard go."""


class BadMessage(ValueError):
    """A message on ``sard/+/person`` or ``sard/+/status`` that is not one (the reason)."""


def _num(doc: dict[str, Any], key: str, lo: float, hi: float) -> float | None:
    value = doc.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise BadMessage(f"{key}: not a number")
    if not lo <= value <= hi:
        raise BadMessage(f"{key}: {value} outside [{lo}, {hi}]")
    return float(value)


def vehicle_of(topic: str, leaf: str) -> str:
    parts = topic.split("/")
    if (
        len(parts) != 3
        or parts[0] != "sard"
        or parts[2] != leaf
        or not VEHICLE_ID.fullmatch(parts[1])
    ):
        raise BadMessage(f"topic {topic[:120]!r} is not sard/<vehicle>/{leaf}")
    return parts[1]


def parse_person(topic: str, payload: bytes) -> FleetSighting:
    """A person message (schema ``sard.alert/2``, image null) as a sighting; `BadMessage`."""
    vehicle = vehicle_of(topic, "person")
    if len(payload) > MAX_PAYLOAD:
        raise BadMessage(f"{len(payload)} bytes (at most {MAX_PAYLOAD})")
    try:
        doc = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as err:
        raise BadMessage(f"not JSON: {err}") from err
    if not isinstance(doc, dict) or doc.get("schema") != "sard.alert/2":
        raise BadMessage("not a sard.alert/2 document")
    track, alert_id, stamp = doc.get("track_id"), doc.get("alert_id"), doc.get("timestamp")
    if track is not None and (isinstance(track, bool) or not isinstance(track, int)):
        raise BadMessage("track_id: not an integer")
    if not isinstance(alert_id, str) or not isinstance(stamp, str) or len(stamp) > 40:
        raise BadMessage("alert_id/timestamp missing")
    fix, drone = doc.get("fix"), doc.get("drone") or {}
    if (fix is not None and not isinstance(fix, dict)) or not isinstance(drone, dict):
        raise BadMessage("fix/drone: not objects")
    fix = fix or {}
    lat, lon = _num(fix, "lat", -90, 90), _num(fix, "lon", -180, 180)
    if (lat is None) != (lon is None):
        raise BadMessage("fix: lat without lon")
    return FleetSighting(
        vehicle=vehicle,
        track_id=track,
        lat=lat,
        lon=lon,
        sigma_m=_num(fix, "sigma_m", 0, 1e7),
        confidence=_num(doc, "confidence", 0, 1),
        timestamp=stamp,
        alert_id=alert_id[:64],
        drone_lat=_num(drone, "lat", -90, 90),
        drone_lon=_num(drone, "lon", -180, 180),
    )


@dataclass
class FleetState:
    """Latest sightings and statuses; `persons` is the merge of what is kept."""

    gate: float = DEFAULT_GATE
    sightings: dict[tuple[str, int | None], FleetSighting] = field(default_factory=dict)
    status: dict[str, str] = field(default_factory=dict)
    """vehicle → ``online``/``offline`` (retained on the broker: known at once)."""
    bad: int = 0
    heard: int = 0
    started: float = field(default_factory=time.time)

    def on_message(self, topic: str, payload: bytes) -> None:
        """One message from ``sard/+/person`` or ``sard/+/status``."""
        try:
            if topic.endswith("/status"):
                self._status(topic, payload)
                return
            sighting = parse_person(topic, payload)
        except BadMessage as err:
            self.bad += 1
            log.warning("fleet_message_refused", topic=topic[:120], reason=str(err))
            return
        self.heard += 1
        key = (sighting.vehicle, sighting.track_id)
        self.sightings.pop(key, None)  # re-inserted last: the dict is oldest-heard first
        self.sightings[key] = sighting
        while len(self.sightings) > MAX_SIGHTINGS:
            del self.sightings[next(iter(self.sightings))]

    def _status(self, topic: str, payload: bytes) -> None:
        vehicle = vehicle_of(topic, "status")
        try:
            doc = json.loads(payload[:4096])
        except (ValueError, UnicodeDecodeError) as err:
            raise BadMessage(f"status: not JSON: {err}") from err
        state = doc.get("state") if isinstance(doc, dict) else None
        if state not in ("online", "offline"):
            raise BadMessage("status: state is neither online nor offline")
        if vehicle in self.status or len(self.status) < 1024:
            self.status[vehicle] = state

    def persons(self) -> list[Person]:
        return merge(self.sightings.values(), self.gate)

    def unlocated(self) -> list[FleetSighting]:
        return sorted((s for s in self.sightings.values() if not s.located), key=lambda s: s.key)

    def document(self) -> dict[str, Any]:
        """What ``/persons`` serves."""
        return {
            "persons": [
                {
                    "id": p.id, "lat": round(p.lat, 7), "lon": round(p.lon, 7),
                    "sigma_m": None if p.sigma_m is None else round(p.sigma_m, 2),
                    "confidence": p.confidence, "last_seen": p.last_seen,
                    "vehicles": list(p.vehicles),
                    "sightings": [_sighting_json(s) for s in p.sightings],
                }
                for p in self.persons()
            ],
            "unlocated": [_sighting_json(s) for s in self.unlocated()],
            "vehicles": dict(sorted(self.status.items())),
            "gate": self.gate,
            "messages": {"heard": self.heard, "refused": self.bad},
        }  # fmt: skip


def _sighting_json(s: FleetSighting) -> dict[str, Any]:
    return {
        "vehicle": s.vehicle, "track_id": s.track_id, "lat": s.lat, "lon": s.lon,
        "sigma_m": s.sigma_m, "confidence": s.confidence, "timestamp": s.timestamp,
        "alert_id": s.alert_id, "drone_lat": s.drone_lat, "drone_lon": s.drone_lon,
    }  # fmt: skip
