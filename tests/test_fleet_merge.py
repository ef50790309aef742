"""The fleet's merge of several drones' tracks (pure; property tests) and the checks on what
it reads from the broker."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sard.earth import distance_m
from sard.fleet.merge import FleetSighting, merge, same_person
from sard.fleet.state import BadMessage, FleetState, parse_person

LAT0, LON0 = 50.2942, 18.6733
M_PER_DEG = 111_195.0


def sighting(vehicle: str, track: int, north_m: float, east_m: float, sigma: float | None = 2.0,
             *, alert: str = "alert_00000000000") -> FleetSighting:  # fmt: skip
    lat = LAT0 + north_m / M_PER_DEG
    lon = LON0 + east_m / (M_PER_DEG * math.cos(math.radians(LAT0)))
    return FleetSighting(vehicle, track, lat, lon, sigma, 0.8, "2026-12-17T10:00:00.000Z",
                         f"{alert}{track}{vehicle}")  # fmt: skip


sightings = st.lists(
    st.builds(
        sighting,
        st.sampled_from(["sysid-1", "sysid-2", "sysid-3"]),
        st.integers(0, 5),
        st.floats(-60, 60),
        st.floats(-60, 60),
        st.floats(0.5, 15),
    ),
    max_size=12,
    unique_by=lambda s: (s.vehicle, s.track_id),
)


@settings(max_examples=200, deadline=None)
@given(sightings, st.randoms(use_true_random=False))
def test_the_merge_does_not_depend_on_the_order(items: list[FleetSighting], rnd: object) -> None:
    shuffled = list(items)
    rnd.shuffle(shuffled)  # type: ignore[attr-defined]
    assert merge(items) == merge(shuffled)


@settings(max_examples=300, deadline=None)
@given(st.builds(sighting, st.just("a"), st.integers(0, 3), st.floats(-50, 50), st.floats(-50, 50),
                 st.floats(0.5, 20)),
       st.builds(sighting, st.just("b"), st.integers(0, 3), st.floats(-50, 50), st.floats(-50, 50),
                 st.floats(0.5, 20)))  # fmt: skip
def test_the_rule_is_symmetric(a: FleetSighting, b: FleetSighting) -> None:
    assert same_person(a, b) == same_person(b, a)
    assert merge([a, b]) == merge([b, a])


@settings(max_examples=200, deadline=None)
@given(sightings)
def test_every_sighting_is_in_exactly_one_person(items: list[FleetSighting]) -> None:
    persons = merge(items)
    seen = [(s.vehicle, s.track_id) for p in persons for s in p.sightings]
    assert sorted(seen) == sorted((s.vehicle, s.track_id) for s in items)
    for p in persons:  # the merged σ is no worse than the best sighting's
        assert p.sigma_m is not None
        assert p.sigma_m <= min(max(1.0, s.sigma_m or 1.0) for s in p.sightings) + 1e-9


@given(st.floats(0, 5.9), st.floats(0.5, 10), st.floats(0, 360))
def test_a_person_seen_by_two_drones_is_one_person(
    frac: float, sigma: float, bearing: float
) -> None:
    """Within the gate (3·sqrt(σ1²+σ2²)): one person with both sightings."""
    d = frac / 6 * 3 * math.sqrt(2) * max(1.0, sigma)  # ≤ 0.98 of the gate
    n, e = d * math.cos(math.radians(bearing)), d * math.sin(math.radians(bearing))
    persons = merge([sighting("sysid-1", 4, 0, 0, sigma), sighting("sysid-2", 9, n, e, sigma)])
    assert len(persons) == 1
    assert persons[0].vehicles == ("sysid-1", "sysid-2")
    assert len(persons[0].sightings) == 2


def test_beyond_the_gate_two_persons_and_one_drone_never_merges_itself() -> None:
    gate = 3 * math.sqrt(2**2 + 2**2)  # 8.49 m
    assert len(merge([sighting("a", 1, 0, 0), sighting("b", 1, gate * 1.05, 0)])) == 2
    assert len(merge([sighting("a", 1, 0, 0), sighting("b", 1, gate * 0.95, 0)])) == 1
    assert len(merge([sighting("a", 1, 0, 0), sighting("a", 2, 0.5, 0)])) == 2
    # the merged fix: inverse-variance weighted, between the two
    p = merge([sighting("a", 1, 0, 0, 1.0), sighting("b", 1, 3, 0, 2.0)])[0]
    assert distance_m((p.lat, p.lon), (LAT0, LON0)) == pytest.approx(3 * 0.2, abs=0.05)
    assert p.sigma_m == pytest.approx(math.sqrt(1 / (1 + 1 / 4)))


def _doc(**changes: object) -> bytes:
    doc: dict[str, object] = {
        "schema": "sard.alert/2", "alert_id": "alert_0123456789abcdef", "track_id": 3,
        "timestamp": "2026-12-17T10:00:00.000Z", "confidence": 0.9,
        "fix": {"lat": LAT0, "lon": LON0, "sigma_m": 2.5, "terrain": "flat-home"},
        "drone": {"lat": LAT0, "lon": LON0},
    }  # fmt: skip
    doc.update(changes)
    return json.dumps(doc).encode()


def test_person_messages_are_checked_as_outside_input() -> None:
    s = parse_person("sard/sysid-7/person", _doc())
    assert (s.vehicle, s.track_id, s.sigma_m) == ("sysid-7", 3, 2.5)
    for topic, payload in [
        ("sard/a/b/person", _doc()),
        ("sard/sp ace/person", _doc()),
        ("sard/v/person", b"not json"),
        ("sard/v/person", _doc(schema="other")),
        ("sard/v/person", _doc(fix={"lat": 91, "lon": 0, "sigma_m": 1})),
        ("sard/v/person", _doc(fix={"lat": 1, "lon": 0, "sigma_m": -1})),
        ("sard/v/person", _doc(track_id="3")),
        ("sard/v/person", b" " * 70_000),
    ]:
        with pytest.raises(BadMessage):
            parse_person(topic, payload)
    state = FleetState()
    state.on_message("sard/v/person", b"{")
    state.on_message("sard/v/status", b'{"state": "online"}')
    state.on_message("sard/v/person", _doc(fix=None))
    doc = state.document()
    assert (doc["messages"], doc["vehicles"]) == ({"heard": 1, "refused": 1}, {"v": "online"})
    assert doc["persons"] == [] and doc["unlocated"][0]["vehicle"] == "v"
