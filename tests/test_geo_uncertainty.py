"""The first-order covariance of a fix against a Monte Carlo of the same noise."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from sard.geo import (
    Intrinsics,
    NoiseModel,
    ground_fix,
    major_sigma,
    orientation_from_angles,
)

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
