"""sitl.scenario: the TOML flight scripts and the pure `pose_at_time` the fake flies."""

from __future__ import annotations

import math
from pathlib import Path

import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sard.geo import euler_matrix, fixed_mount_orientation, matrix_quaternion
from sitl.demo import scenario_path
from sitl.scenario import (
    Flight,
    Scenario,
    ScenarioError,
    _fixed_camera,
    load_scenario,
    pose_at_time,
    scenario_from_dict,
)

SCENARIOS = Path(__file__).resolve().parents[1] / "sitl" / "scenarios"


def _ned(sc: Scenario, t: float) -> tuple[float, float, float]:
    p = pose_at_time(sc, t)
    n, e, d = pymap3d.geodetic2ned(
        p.lat_deg,
        p.lon_deg,
        p.alt_amsl_m,
        sc.origin.lat_deg,
        sc.origin.lon_deg,
        sc.origin.alt_amsl_m,
    )
    return float(n), float(e), float(d)


@pytest.mark.parametrize("name", ["hover", "orbit", "lawnmower"])
def test_shipped_scenarios_load(name: str) -> None:
    sc = load_scenario(SCENARIOS / f"{name}.toml")
    assert sc.name == name and sc.flight.pattern == name
    p = pose_at_time(sc, 100.0)
    assert p.armed and p.in_air and abs(p.alt_rel_m - sc.flight.altitude_m) < 1e-6


@given(t=st.floats(20, 2000))
def test_orbit_keeps_radius_and_camera_on_the_centre(t: float) -> None:
    sc = Scenario(
        flight=Flight(
            pattern="orbit", radius_m=40.0, center_north_m=10.0, center_east_m=-5.0, altitude_m=30.0
        )
    )
    n, e, d = _ned(sc, t)
    assert math.hypot(n - 10.0, e + 5.0) == pytest.approx(40.0, abs=0.05)
    assert -d == pytest.approx(30.0, abs=0.05)
    p = pose_at_time(sc, t)
    bearing = math.degrees(math.atan2(-5.0 - e, 10.0 - n)) % 360
    assert abs((p.gimbal_yaw_deg - bearing + 180) % 360 - 180) < 0.5
    assert p.gimbal_pitch_deg == pytest.approx(-math.degrees(math.atan2(30, 40)), abs=0.1)
    assert p.roll_deg > 0  # clockwise turn: right wing down


@given(t=st.floats(20, 5000))
def test_lawnmower_stays_in_its_box(t: float) -> None:
    f = Flight(pattern="lawnmower", length_m=100.0, width_m=60.0, spacing_m=20.0, heading_deg=0)
    n, e, _ = _ned(Scenario(flight=f), t)
    assert -50.1 <= n <= 50.1 and -30.1 <= e <= 30.1


def test_velocity_matches_the_path() -> None:
    sc = Scenario(flight=Flight(pattern="orbit", speed_m_s=5.0))
    a, b = _ned(sc, 30.0), _ned(sc, 30.1)
    p = pose_at_time(sc, 30.05)
    assert (b[0] - a[0]) / 0.1 == pytest.approx(p.vn_m_s, abs=0.05)
    assert (b[1] - a[1]) / 0.1 == pytest.approx(p.ve_m_s, abs=0.05)


def test_arm_climb_land_disarm() -> None:
    sc = Scenario(
        arm_at_s=2.0, disarm_at_s=40.0, flight=Flight(altitude_m=30.0, climb_rate_m_s=3.0)
    )
    assert not pose_at_time(sc, 1.0).armed and pose_at_time(sc, 1.0).alt_rel_m == 0
    assert pose_at_time(sc, 7.0).alt_rel_m == pytest.approx(15.0)
    assert pose_at_time(sc, 7.0).vd_m_s == -3.0
    assert pose_at_time(sc, 20.0).alt_rel_m == 30.0
    assert pose_at_time(sc, 35.0).alt_rel_m == pytest.approx(15.0)
    assert not pose_at_time(sc, 41.0).armed and not pose_at_time(sc, 41.0).in_air


@pytest.mark.parametrize(
    ("raw", "match"),
    [
        ({"colour": "red"}, "unknown key 'colour'"),
        ({"flight": {"pattern": "spiral"}}, "flight.pattern"),
        ({"flight": {"altitude_m": "high"}}, "flight.altitude_m: expected float"),
        ({"origin": {"lat_deg": 91.0}}, "origin"),
        ({"arm_at_s": 5.0, "disarm_at_s": 1.0}, "disarm_at_s"),
        ({"flight": {"speed_m_s": float("nan")}}, "flight.speed_m_s: not a finite"),
    ],
)
def test_bad_scenarios_are_refused_with_the_field(raw: dict[str, object], match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        scenario_from_dict(raw)


def test_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [", encoding="utf-8")
    with pytest.raises(ScenarioError, match="not TOML"):
        load_scenario(bad)


def test_a_hover_away_from_home_takes_off_at_home_and_flies_there() -> None:
    """The launch crew's geometry: climb at home, then a straight line out at speed_m_s."""
    out = Flight(pattern="hover", altitude_m=15.0, climb_rate_m_s=3.0, speed_m_s=10.0,
                 center_north_m=60.0, center_east_m=80.0)  # fmt: skip
    sc = Scenario(arm_at_s=1.0, flight=out)
    on_ground = pose_at_time(sc, 0.5)
    assert not on_ground.in_air and not on_ground.armed
    for t in (0.5, 3.0, 6.0):  # on the ground and climbing: over home
        n, e, _ = _ned(sc, t)
        assert math.hypot(n, e) < 1e-3
    assert pose_at_time(sc, 3.0).in_air
    n, e, _ = _ned(sc, 11.0)  # 5 s after the climb: 50 m along the 100 m leg
    assert [n, e] == pytest.approx([30.0, 40.0], abs=0.01)
    assert math.hypot(pose_at_time(sc, 11.0).vn_m_s, pose_at_time(sc, 11.0).ve_m_s) == 10.0
    n, e, _ = _ned(sc, 30.0)
    assert [n, e] == pytest.approx([60.0, 80.0], abs=0.01)
    assert pose_at_time(sc, 30.0).vn_m_s == 0.0
    still = Scenario(flight=Flight(pattern="hover", speed_m_s=0.0, center_north_m=60.0))
    assert _ned(still, 0.0)[0] == pytest.approx(60.0, abs=0.01)  # speed 0: there from the start


@settings(deadline=None)
@given(st.floats(0.0, 359.0), st.floats(-15.0, 15.0), st.floats(-20.0, 20.0), st.floats(-85.0, 0.0))
def test_a_fixed_mount_scenario_camera_agrees_with_sard_geo(
    yaw: float, pitch: float, roll: float, mount: float
) -> None:
    """The scene's camera of a fixed mount (the earth-frame angles the renderer draws with,
    built from the axes in `sitl.scenario`) is sard's `fixed_mount_orientation` of the same
    attitude: two implementations checking each other."""
    g_yaw, g_pitch, g_roll = _fixed_camera(yaw, pitch, roll, mount)
    sard = fixed_mount_orientation(
        matrix_quaternion(euler_matrix(yaw, pitch, roll)), mount_pitch_deg=mount
    )
    assert euler_matrix(g_yaw, g_pitch, g_roll) == pytest.approx(sard.matrix, abs=1e-9)


def test_the_fixed_mount_scenario_has_no_gimbal_and_tilts_with_the_body() -> None:
    sc = load_scenario(scenario_path("fixed-mount"))
    assert sc.flight.mount == "fixed" and sc.flight.mount_pitch_deg == -60.0
    out, hover = pose_at_time(sc, 6.0), pose_at_time(sc, 60.0)  # flying out at 15 m/s; hovering
    assert hover.gimbal_pitch_deg == pytest.approx(-60.0)
    assert out.pitch_deg < -5 and out.gimbal_pitch_deg == pytest.approx(-60.0 + out.pitch_deg)
    with pytest.raises(ScenarioError, match="mount_pitch_deg"):
        scenario_from_dict({"flight": {"mount": "fixed", "mount_pitch_deg": 10.0}})
    with pytest.raises(ScenarioError, match=r"flight\.mount"):
        scenario_from_dict({"flight": {"mount": "wing"}})
