"""The first-order covariance of a fix against a Monte Carlo of the same noise."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from sard.geo import (
    Fixes,
    Intrinsics,
    NoiseModel,
    ground_fix,
    major_sigma,
    orientation_from_angles,
)
from sard.geo.fix import with_timing
from sard.geo.uncertainty import timing_covariance

NOISE = NoiseModel(
    sigma_gps_m=1.0,
    sigma_alt_m=0.5,
    sigma_heading_deg=2.0,
    sigma_attitude_deg=1.0,
    sigma_pixel_px=3.0,
)
INS = Intrinsics.from_fov(1920, 1080, 76.0, 49.0)
SAMPLES = 4000


def _monte_carlo(
    method: str, *, yaw: float, gp: float, alt: float, u: float, v: float, seed: int
) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = SAMPLES
    rad_roll = NOISE.sigma_attitude_deg if method == "camera" else 0.0
    o = orientation_from_angles(
        yaw + rng.normal(0, NOISE.sigma_heading_deg, n),
        gimbal_pitch_deg=gp + rng.normal(0, NOISE.sigma_attitude_deg, n),
        gimbal_roll_deg=rng.normal(0, rad_roll, n),
    )
    fix = ground_fix(
        50.0, 18.0,
        alt + rng.normal(0, NOISE.sigma_alt_m, n),
        u + rng.normal(0, NOISE.sigma_pixel_px, n),
        v + rng.normal(0, NOISE.sigma_pixel_px, n),
        orientation=o, intrinsics=INS, method=method,  # type: ignore[arg-type]
    )  # fmt: skip
    ok = fix.ok
    pts = np.stack([fix.north_m[ok], fix.east_m[ok]], axis=1)
    pts += rng.normal(0, NOISE.sigma_gps_m, pts.shape)
    return np.cov(pts.T)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    method=st.sampled_from(["camera", "paper"]),
    yaw=st.floats(0, 360),
    gp=st.floats(-90, -35),
    alt=st.floats(10, 150),
    u=st.floats(100, 1820),
    v=st.floats(100, 980),
    seed=st.integers(0, 2**16),
)
def test_covariance_matches_monte_carlo(
    *, method: str, yaw: float, gp: float, alt: float, u: float, v: float, seed: int
) -> None:
    o = orientation_from_angles(yaw, gimbal_pitch_deg=gp)
    fix = ground_fix(
        50.0, 18.0, alt, u, v, orientation=o, intrinsics=INS, method=method,  # type: ignore[arg-type]
        noise=NOISE,
    )  # fmt: skip
    assert fix.ok[0]
    depression = np.degrees(np.arctan2(alt, np.hypot(fix.north_m[0], fix.east_m[0])))
    assume(depression > 20)  # far from the horizon, where first order holds
    mc = _monte_carlo(method, yaw=yaw, gp=gp, alt=alt, u=u, v=v, seed=seed)
    mc_sigma = float(major_sigma(mc[None])[0])
    assert fix.sigma_m[0] == pytest.approx(mc_sigma, rel=0.10)
    # The whole ellipse, not only its major axis: traces agree too.
    assert np.trace(fix.cov[0]) == pytest.approx(np.trace(mc), rel=0.12)


def test_sigma_grows_with_height_and_obliquity() -> None:
    o_nadir = orientation_from_angles(0.0, gimbal_pitch_deg=-90.0)
    o_oblique = orientation_from_angles(0.0, gimbal_pitch_deg=-30.0)
    low = ground_fix(50.0, 18.0, 15.0, 960, 540, orientation=o_nadir, intrinsics=INS)
    high = ground_fix(50.0, 18.0, 120.0, 960, 540, orientation=o_nadir, intrinsics=INS)
    oblique = ground_fix(50.0, 18.0, 120.0, 960, 540, orientation=o_oblique, intrinsics=INS)
    assert low.sigma_m[0] < high.sigma_m[0] < oblique.sigma_m[0]
    # With no noise at all, no uncertainty is left.
    zero = NoiseModel(0.0, 0.0, 0.0, 0.0, 0.0)
    exact = ground_fix(
        50.0, 18.0, 30.0, 960, 540, orientation=o_oblique, intrinsics=INS, noise=zero
    )
    assert exact.sigma_m[0] == 0.0
    # GPS alone: an isotropic circle of that radius.
    gps = ground_fix(
        50.0, 18.0, 30.0, 960, 540, orientation=o_oblique, intrinsics=INS,
        noise=NoiseModel(2.0, 0.0, 0.0, 0.0, 0.0),
    )  # fmt: skip
    assert gps.cov[0] == pytest.approx(np.eye(2) * 4.0)


# --------------------------------------------------------------------------- timing term
def _fixes_at(yaw: float, gp: float) -> Fixes:
    o = orientation_from_angles(np.full(3, yaw), gimbal_pitch_deg=np.full(3, gp))
    return ground_fix(47.0, 8.0, 60.0, [200.0, 960.0, 1700.0], [300.0, 540.0, 900.0],
                      orientation=o, intrinsics=INS, noise=NOISE)  # fmt: skip


motion = st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-60, 60))


@given(st.floats(0, 359), st.floats(-89, -30), st.floats(0, 1.0))
def test_timing_adds_nothing_when_still(yaw: float, gp: float, sigma_t: float) -> None:
    fixes = _fixes_at(yaw, gp)
    still = with_timing(fixes, velocity_ne=(0.0, 0.0), turn_rate_dps=0.0, sigma_t_s=sigma_t)
    np.testing.assert_array_equal(still.sigma_m, fixes.sigma_m)
    exact = with_timing(fixes, velocity_ne=(5.0, 1.0), turn_rate_dps=20.0, sigma_t_s=0.0)
    np.testing.assert_array_equal(exact.sigma_m, fixes.sigma_m)


@given(st.floats(0, 359), st.floats(-89, -30), motion, st.floats(0, 0.5), st.floats(0, 0.5))
def test_timing_is_monotone_in_latency_sigma(
    yaw: float, gp: float, m: tuple[float, float, float], s1: float, s2: float
) -> None:
    fixes = _fixes_at(yaw, gp)
    lo, hi = sorted((s1, s2))
    a = with_timing(fixes, velocity_ne=(m[0], m[1]), turn_rate_dps=m[2], sigma_t_s=lo)
    b = with_timing(fixes, velocity_ne=(m[0], m[1]), turn_rate_dps=m[2], sigma_t_s=hi)
    assert np.all(fixes.sigma_m <= a.sigma_m + 1e-9)
    assert np.all(a.sigma_m <= b.sigma_m + 1e-9)


@given(st.floats(0.5, 20), st.floats(0.01, 0.5))
def test_speed_alone_adds_speed_times_sigma_in_quadrature_at_most(
    speed: float, sigma_t: float
) -> None:
    fixes = _fixes_at(0.0, -90.0)
    out = with_timing(fixes, velocity_ne=(speed, 0.0), turn_rate_dps=0.0, sigma_t_s=sigma_t)
    bound = np.sqrt(fixes.sigma_m**2 + (speed * sigma_t) ** 2)
    assert np.all(out.sigma_m <= bound + 1e-9)
    assert np.all(out.sigma_m >= np.maximum(fixes.sigma_m, speed * sigma_t) - 1e-9)


def test_a_turn_costs_rate_times_sigma_times_range() -> None:
    """A fix 100 m ahead, a 30°/s turn, σt 0.1 s: ≈ 100 × 0.52 × 0.1 = 5.2 m across."""
    n, e = np.array([100.0]), np.array([0.0])
    cov = timing_covariance(n, e, velocity_ne=(0.0, 0.0), turn_rate_dps=30.0, sigma_t_s=0.1)
    assert cov[0, 0, 0] == 0.0
    assert np.isclose(np.sqrt(cov[0, 1, 1]), 100 * np.deg2rad(30.0) * 0.1)
