"""The launch gate: no alert on the ground, below the minimum height, or near home / take-off."""

from __future__ import annotations

import math

import pymap3d
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sard.alerts.gate import SIGMA_K, GateRule, Vehicle, near_site, withheld
from sard.config import parse_config
from sard.earth import LatLon, distance_m

HOME: LatLon = (50.294249, 18.673323)
RULE = GateRule()
FLYING = Vehicle(in_air=True, height_m=15.0, sites=[HOME])


def at(north_m: float, east_m: float = 0.0, origin: LatLon = HOME) -> LatLon:
    lat, lon, _ = pymap3d.ned2geodetic(north_m, east_m, 0.0, origin[0], origin[1], 0.0)
    return float(lat), float(lon)


def test_defaults_match_the_config() -> None:
    assert GateRule.from_config(parse_config({}).alerts) == RULE == GateRule(True, 5.0, 30.0)


def test_the_launch_crew_is_withheld_with_the_first_reason_that_applies() -> None:
    pilot = at(5.0)
    assert withheld(RULE, Vehicle(False, 0.0, [HOME]), pilot, 1.0) == "on_ground"
    assert withheld(RULE, Vehicle(True, 3.0, [HOME]), pilot, 1.0) == "below_min_height"
    assert withheld(RULE, FLYING, pilot, 1.0) == "near_home"
    assert withheld(RULE, FLYING, at(200.0), 3.0) is None


def test_the_take_off_point_excludes_like_home() -> None:
    take_off = at(500.0)
    vehicle = Vehicle(True, 20.0, [HOME, take_off])
    assert withheld(RULE, vehicle, at(510.0), 1.0) == "near_home"
    assert withheld(RULE, vehicle, at(250.0), 1.0) is None


def test_unknown_state_does_not_close_the_gate() -> None:
    """No landed state, height or home reported: only what is known can withhold."""
    assert withheld(RULE, Vehicle(None, None, []), at(5.0), 1.0) is None
    assert withheld(RULE, Vehicle(None, 15.0, [HOME]), at(5.0), 1.0) == "near_home"


def test_each_threshold_turns_off() -> None:
    off = GateRule(require_in_air=False, min_height_m=0.0, exclusion_radius_m=0.0)
    assert withheld(off, Vehicle(False, 0.0, [HOME]), HOME, 1.0) is None


@pytest.mark.parametrize(("north_m", "sigma_m", "held"), [
    (40.0, 4.0, False),   # 40 − 8 = 32 ≥ 30
    (40.0, 6.0, True),    # 40 − 12 = 28 < 30: may lie inside
    (29.0, 0.0, True),
    (300.0, math.nan, True),   # no sigma: cannot be shown clear
    (300.0, math.inf, True),
])  # fmt: skip
def test_the_fix_must_clear_the_radius_by_two_sigma(
    north_m: float, sigma_m: float, held: bool
) -> None:
    assert near_site(RULE, at(north_m), sigma_m, [HOME]) is held


@given(
    north=st.floats(-2000, 2000), east=st.floats(-2000, 2000), sigma=st.floats(0, 200),
    radius=st.floats(0, 500),
)  # fmt: skip
def test_near_site_is_the_two_sigma_rule(
    north: float, east: float, sigma: float, radius: float
) -> None:
    rule = GateRule(exclusion_radius_m=radius)
    fix = at(north, east)
    d = distance_m(HOME, fix)
    assert d == pytest.approx(math.hypot(north, east), rel=5e-3, abs=1e-3)  # a sphere, not WGS84
    if abs(d - SIGMA_K * sigma - radius) > 1e-6:
        assert near_site(rule, fix, sigma, [HOME]) is (radius > 0 and d - SIGMA_K * sigma < radius)
    # a better fix (smaller sigma) is never excluded where a worse one passed
    if not near_site(rule, fix, sigma, [HOME]):
        assert not near_site(rule, fix, sigma / 2, [HOME])


@given(height=st.floats(0, 100), min_height=st.floats(0, 50), in_air=st.booleans())
def test_flying_high_enough_far_out_always_opens(
    height: float, min_height: float, in_air: bool
) -> None:
    rule = GateRule(min_height_m=min_height)
    reason = withheld(rule, Vehicle(in_air, height, [HOME]), at(1000.0), 2.0)
    if not in_air:
        assert reason == "on_ground"
    elif min_height > 0 and height < min_height:
        assert reason == "below_min_height"
    else:
        assert reason is None
