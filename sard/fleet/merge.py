"""Merging several drones' tracks into one list of persons (pure; `sard fleet`).

Each drone publishes its confirmed tracks (`sard/<vehicle>/person`); the fleet keeps the latest
sighting per (vehicle, track) and merges them. **The rule**: two located sightings of
*different* vehicles are the same person when the distance between their fixes is at most
``gate`` (default 3) times their combined 1-σ uncertainty,

    d(a, b) ≤ gate · sqrt(σa² + σb²)     (σ floored at `MIN_SIGMA_M`),

and a person is a connected component of that relation (so the result depends neither on the
order the messages came in nor on which of two drones is "first"). Two tracks of one vehicle
are never joined directly: its own tracker kept them apart. The merged position is the
inverse-variance weighted mean of the sightings (its σ the combined one); a sighting without a
fix (``fix: null``) merges with nothing and is listed apart, at the drone's position.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from sard.earth import distance_m

MIN_SIGMA_M = 1.0
"""A fix is never trusted to better than a metre (a σ of 0 would gate at 0 m)."""
DEFAULT_GATE = 3.0


@dataclass(frozen=True, slots=True)
class FleetSighting:
    """One vehicle's latest word on one of its tracks (from its person message)."""

    vehicle: str
    track_id: int | None
    lat: float | None
    lon: float | None
    """The fix; None: not located (``drone_lat``/``drone_lon`` are where to look)."""
    sigma_m: float | None
    confidence: float | None
    timestamp: str
    alert_id: str
    drone_lat: float | None = None
    drone_lon: float | None = None

    @property
    def key(self) -> tuple[str, int, str]:
        """What the merge sorts by (total and stable: the alert id breaks ties)."""
        return self.vehicle, -1 if self.track_id is None else self.track_id, self.alert_id

    @property
    def located(self) -> bool:
        return self.lat is not None and self.lon is not None


@dataclass(frozen=True, slots=True)
class Person:
    """One person of the merged list, with every sighting that is them."""

    id: str
    """``<vehicle>/<track>`` of its first sighting (in `FleetSighting.key` order)."""
    lat: float
    lon: float
    sigma_m: float | None
    """Combined 1-σ (m); None for a lone sighting whose σ is unknown."""
    confidence: float | None
    last_seen: str
    sightings: tuple[FleetSighting, ...]

    @property
    def vehicles(self) -> tuple[str, ...]:
        return tuple(sorted({s.vehicle for s in self.sightings}))


def _sigma(s: FleetSighting) -> float:
    sigma = s.sigma_m
    return MIN_SIGMA_M if sigma is None or not math.isfinite(sigma) else max(MIN_SIGMA_M, sigma)


def same_person(a: FleetSighting, b: FleetSighting, gate: float = DEFAULT_GATE) -> bool:
    """The rule of the module docstring (symmetric: ``same_person(a, b) == same_person(b, a)``)."""
    if a.vehicle == b.vehicle or not (a.located and b.located) or a.sigma_m is None:
        return False
    if b.sigma_m is None:
        return False
    assert a.lat is not None and a.lon is not None and b.lat is not None and b.lon is not None
    # summed in a fixed order: the same float either way round
    lo, hi = sorted((_sigma(a), _sigma(b)))
    return distance_m((a.lat, a.lon), (b.lat, b.lon)) <= gate * math.sqrt(lo * lo + hi * hi)


def merge(sightings: Iterable[FleetSighting], gate: float = DEFAULT_GATE) -> list[Person]:
    """The located sightings as persons (connected components of `same_person`), sorted by id.

    A sighting without ``sigma_m`` (unknown uncertainty) stays a person of its own.
    """
    items = sorted((s for s in sightings if s.located), key=lambda s: s.key)
    parent = list(range(len(items)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(len(items)):
        for j in range(i + 1, len(items)):
            if same_person(items[i], items[j], gate):
                ri, rj = root(i), root(j)
                if ri != rj:
                    parent[max(ri, rj)] = min(ri, rj)
    groups: dict[int, list[FleetSighting]] = {}
    for i, s in enumerate(items):
        groups.setdefault(root(i), []).append(s)
    return sorted((_person(g) for g in groups.values()), key=lambda p: p.id)


def _person(group: list[FleetSighting]) -> Person:
    """The group (in key order) as one person: inverse-variance mean and σ."""
    weights = [1.0 / _sigma(s) ** 2 for s in group]
    total = math.fsum(weights)
    lat = math.fsum(w * s.lat for w, s in zip(weights, group, strict=True) if s.lat is not None)
    lon = math.fsum(w * s.lon for w, s in zip(weights, group, strict=True) if s.lon is not None)
    scores = [s.confidence for s in group if s.confidence is not None]
    first = group[0]
    track = "?" if first.track_id is None else str(first.track_id)
    return Person(
        id=f"{first.vehicle}/{track}",
        lat=lat / total,
        lon=lon / total,
        sigma_m=None if any(s.sigma_m is None for s in group) else math.sqrt(1.0 / total),
        confidence=max(scores) if scores else None,
        last_seen=max(s.timestamp for s in group),
        sightings=tuple(group),
    )
