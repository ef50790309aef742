"""The ray-march and `terrain_fix`: flat DEM = flat fix, a plane's analytic crossing, a ridge
hides the valley, coverage and range, and the DEM's sigma through the grazing angle."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from dem_support import LocalTerrain
from hypothesis import given, settings
from hypothesis import strategies as st

from sard.geo import Intrinsics, ground_fix, orientation_from_angles
from sard.geo.camera import ray_directions
from sard.geo.datum import FlatTerrain, TerrainProvider
from sard.geo.fix import STATUS_NO_INTERSECTION, STATUS_OK, Fixes
from sard.geo.raymarch import BELOW, HIT, MISS, UNCOVERED, _radii, march
from sard.geo.terrain import terrain_fix

LAT0, LON0 = 46.3, 7.6
INS = Intrinsics.from_fov(640, 480, 70.0, 54.0)


def _dirs(yaw: float, pitch: float, u: float = 320, v: float = 240) -> np.ndarray:
    return ray_directions(INS, u, v, orientation_from_angles(yaw, gimbal_pitch_deg=pitch))


def _fix(  # noqa: PLR0917
    terrain: TerrainProvider,
    alt: float,
    yaw: float,
    pitch: float,
    u: float,
    v: float,
    *,
    sigma: float = 0.0,
    flat_alt: float = 50.0,
    max_range_m: float = 2000.0,
) -> Fixes:
    return terrain_fix(
        LAT0, LON0, alt, u, v, orientation=orientation_from_angles(yaw, gimbal_pitch_deg=pitch),
        intrinsics=INS, terrain=terrain, resolution_m=10.0, dem_sigma_m=sigma,
        flat_alt_m=flat_alt, flat_source="flat-home", max_range_m=max_range_m,
    )  # fmt: skip


@settings(max_examples=60, deadline=None)
@given(
    elev=st.floats(-100, 3000),
    height=st.floats(20, 150),
    yaw=st.floats(-180, 180),
    pitch=st.floats(-90, -25),
    u=st.floats(0, 639),
    v=st.floats(0, 479),
)
def test_over_a_flat_dem_it_is_the_flat_fix(  # noqa: PLR0917
    elev: float, height: float, yaw: float, pitch: float, u: float, v: float
) -> None:
    """Within the earth's curvature (s²/2R over the ray, ≤ 3 cm at these ranges)."""
    flat = ground_fix(
        LAT0, LON0, height, u, v, orientation=orientation_from_angles(yaw, gimbal_pitch_deg=pitch),
        intrinsics=INS,
    )  # fmt: skip
    dem = _fix(FlatTerrain(elev), elev + height, yaw, pitch, u, v)
    assert dem.status[0] == flat.status[0]
    if flat.status[0] != STATUS_OK:  # an edge pixel at the horizon, or beyond the range
        return
    r = math.hypot(flat.north_m[0], flat.east_m[0])
    tol = 1e-3 + 3 * r * r / (2 * 6.37e6) * r / height
    assert abs(dem.north_m[0] - flat.north_m[0]) < tol
    assert abs(dem.east_m[0] - flat.east_m[0]) < tol
    assert dem.terrain is not None
    assert dem.terrain[0] == "dem"
    assert dem.ground_alt_m is not None
    assert dem.ground_alt_m[0] == pytest.approx(elev)


@settings(max_examples=60, deadline=None)
@given(
    gn=st.floats(-0.4, 0.4),
    ge=st.floats(-0.4, 0.4),
    height=st.floats(30, 150),
    yaw=st.floats(-180, 180),
    pitch=st.floats(-90, -30),
)
def test_over_a_plane_it_meets_the_analytic_crossing(
    gn: float, ge: float, height: float, yaw: float, pitch: float
) -> None:
    """Plane h = 500 + gn·north + ge·east: the ray A − t·dz + s²/2R = h solved exactly."""
    terrain = LocalTerrain(LAT0, LON0, lambda n, e: 500 + gn * n + ge * e, alt0=500 + height)
    d = _dirs(yaw, pitch)
    d = d / np.linalg.norm(d)
    dn, de, dz = d[0]
    m, nn = _radii(np.array([LAT0]))
    radius = math.sqrt(m[0] * nn[0]) + 500 + height
    a_q, b_q, c_q = (dn * dn + de * de) / (2 * radius), -(dz + gn * dn + ge * de), height
    if b_q >= -0.05:
        return  # the ray runs along or away from the slope: no crossing in front
    t = (-b_q - math.sqrt(b_q * b_q - 4 * a_q * c_q)) / (2 * a_q) if a_q > 1e-12 else -c_q / b_q
    if t * math.hypot(dn, de) > 1500:
        return
    hits = march(LAT0, LON0, 500 + height, d, terrain, max_range_m=2000, step_m=2.0)
    assert hits.outcome[0] == HIT
    assert hits.north_m[0] == pytest.approx(dn * t, abs=1e-3)
    assert hits.east_m[0] == pytest.approx(de * t, abs=1e-3)
    assert hits.ground_alt_m[0] == pytest.approx(500 + gn * dn * t + ge * de * t, abs=1e-3)
    # 1/tan(grazing): the terrain's rise along the ray plus the ray's depression.
    hlen = math.hypot(dn, de)
    slope = (gn * dn + ge * de) / hlen if hlen > 1e-9 else 0.0
    expected = hlen / max(dz + slope * hlen, 1e-3)
    assert hits.horizontal_per_vertical[0] == pytest.approx(expected, rel=1e-3, abs=1e-6)


def _ridge(n: Any, e: Any) -> Any:
    """A valley floor at 0 m with a ridge 60 m high, 2 m wide at its top, 100 m north."""
    return np.clip(60 - 10 * np.abs(n - 100), 0, None) + 0 * e


def test_a_ridge_hides_the_valley_behind_it() -> None:
    terrain = LocalTerrain(LAT0, LON0, _ridge)
    # From 40 m, 11.3° down: flat ground 200 m north; the ridge (60 m) is in the way.
    pitch = -math.degrees(math.atan2(40, 200))
    hits = march(LAT0, LON0, 40.0, _dirs(0.0, pitch), terrain, step_m=1.0)
    assert hits.outcome[0] == HIT
    assert 94 < hits.north_m[0] < 100  # its near face, not the valley floor at 200 m
    # Over the ridge's top (from 100 m up): the valley floor behind it.
    pitch = -math.degrees(math.atan2(100, 300))
    hits = march(LAT0, LON0, 100.0, _dirs(0.0, pitch), terrain, step_m=1.0)
    assert hits.north_m[0] == pytest.approx(300, abs=0.05)  # 2 cm: the earth's curvature


def test_coverage_range_and_below() -> None:
    covered = LocalTerrain(LAT0, LON0, lambda n, e: np.where(n < 50, 0.0, np.nan) + 0 * e)
    flat = FlatTerrain(0.0)
    down_north = _dirs(0.0, -20.0)
    assert march(LAT0, LON0, 40.0, down_north, covered).outcome[0] == UNCOVERED
    up = _dirs(0.0, 10.0, v=0)
    assert march(LAT0, LON0, 40.0, up, flat, max_range_m=500).outcome[0] == MISS
    level = _dirs(0.0, -1.0)  # meets the ground 2.3 km away
    assert march(LAT0, LON0, 40.0, level, flat, max_range_m=1000).outcome[0] == MISS
    assert march(LAT0, LON0, -5.0, down_north, flat).outcome[0] == BELOW

    fixes = _fix(covered, 40.0, 0.0, -20.0, 320, 240, flat_alt=40.0)
    assert fixes.status[0] == STATUS_OK
    assert fixes.terrain is not None
    assert fixes.terrain[0] == "flat-home"  # the ray left the DEM: the flat datum
    assert fixes.north_m[0] == pytest.approx(40 / math.tan(math.radians(20)), abs=1e-6)
    missed = _fix(flat, 40.0, 0.0, -1.0, 320, 240, max_range_m=1000)
    assert missed.status[0] == STATUS_NO_INTERSECTION
    assert "no terrain within" in missed.reason[0]
    unknown = _fix(flat, math.nan, 0.0, -45.0, 320, 240, flat_alt=40.0)
    assert unknown.terrain is not None
    assert unknown.terrain[0] == "flat-home"  # no AMSL altitude: flat


@pytest.mark.parametrize("pitch", [-80.0, -30.0, -8.0])
def test_dem_sigma_enters_through_the_grazing_angle(pitch: float) -> None:
    """Over flat ground, σ_dem/tan(depression) along the ray: 10× larger at 8° than at 80°."""
    plain = _fix(FlatTerrain(0.0), 60.0, 30.0, pitch, 320, 240, sigma=0.0)
    with_dem = _fix(FlatTerrain(0.0), 60.0, 30.0, pitch, 320, 240, sigma=5.0)
    extra = with_dem.cov[0] - plain.cov[0]
    along = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    expected = 5.0 / math.tan(math.radians(-pitch))
    assert along @ extra @ along == pytest.approx(expected**2, rel=1e-3)
    assert with_dem.sigma_m[0] >= plain.sigma_m[0]


def test_march_is_vectorised_over_rays() -> None:
    terrain = LocalTerrain(LAT0, LON0, lambda n, e: 0.1 * n + 0 * e)
    d = np.concatenate([_dirs(yaw, -40.0) for yaw in range(0, 360, 30)])
    hits = march(LAT0, LON0, 80.0, d, terrain)
    assert (hits.outcome == HIT).all()
    single = [march(LAT0, LON0, 80.0, d[i : i + 1], terrain).north_m[0] for i in range(len(d))]
    np.testing.assert_allclose(hits.north_m, single, atol=1e-9)
