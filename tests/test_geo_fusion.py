"""Fusion of one track's fixes: weights, gating, the excess-scatter term, degenerate input."""

from __future__ import annotations

import numpy as np
import pymap3d
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sard.geo import fuse_fixes

LAT0, LON0 = 50.0, 18.0


def _to_latlon(north: np.ndarray, east: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lat, lon, _ = pymap3d.ned2geodetic(north, east, 0.0, LAT0, LON0, 0.0)
    return np.asarray(lat), np.asarray(lon)


def _offset(lat: float, lon: float) -> tuple[float, float]:
    n, e, _ = pymap3d.geodetic2ned(lat, lon, 0.0, LAT0, LON0, 0.0)
    return float(n), float(e)


def test_consistent_fixes_give_the_weighted_mean_and_its_sigma() -> None:
    rng = np.random.default_rng(3)
    n = 200
    sig = rng.uniform(0.5, 3.0, n)
    cov = np.einsum("n,ij->nij", sig**2, np.eye(2))
    pts = rng.normal(0, 1, (n, 2)) * sig[:, None] + [10.0, -5.0]
    fused = fuse_fixes(*_to_latlon(pts[:, 0], pts[:, 1]), cov)
    w = 1 / sig**2
    expected = (pts * w[:, None]).sum(axis=0) / w.sum()
    # The 99 % gate drops ~1 % of honest fixes: a few cm from the full weighted mean at most.
    assert _offset(fused.lat, fused.lon) == pytest.approx(tuple(expected), abs=0.06)
    assert fused.sigma_m == pytest.approx(1 / np.sqrt(w.sum()), rel=0.15)
    assert fused.n_used >= 195 and fused.n_used + fused.n_rejected == n


def test_outliers_are_rejected_and_failed_fixes_ignored() -> None:
    rng = np.random.default_rng(4)
    good = rng.normal(0, 1.0, (30, 2))
    wild = np.array([[80.0, 80.0], [-60.0, 40.0], [0.0, 120.0]])
    pts = np.vstack([good, wild])
    lat, lon = _to_latlon(pts[:, 0], pts[:, 1])
    lat = np.append(lat, np.nan)
    lon = np.append(lon, np.nan)
    cov = np.broadcast_to(np.eye(2), (34, 2, 2)).copy()
    fused = fuse_fixes(lat, lon, cov)
    assert fused.n_used <= 30 and fused.n_rejected >= 4
    assert np.hypot(*_offset(fused.lat, fused.lon)) < 0.6
    mean_of_all = np.hypot(*pts.mean(axis=0))
    assert mean_of_all > 5  # the plain mean is dragged off; the gate is what saves the fix


def test_ring_of_biased_fixes_keeps_all_and_widens_sigma() -> None:
    # A heading-fixed bias while orbiting the target draws a ring around it.
    ang = np.linspace(0, 2 * np.pi, 15, endpoint=False)
    pts = 5.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    cov = np.broadcast_to(np.eye(2) * 1.5**2, (15, 2, 2)).copy()
    fused = fuse_fixes(*_to_latlon(pts[:, 0], pts[:, 1]), cov)
    assert fused.n_used == 15
    assert np.hypot(*_offset(fused.lat, fused.lon)) < 0.05
    assert fused.tau_m > 2.5  # the excess scatter is measured, not ignored
    assert fused.sigma_m > 1.5 / np.sqrt(15) * 1.5


def test_degenerate_inputs() -> None:
    nothing = fuse_fixes([np.nan], [np.nan], np.full((1, 2, 2), np.nan))
    assert nothing.n_used == 0 and nothing.n_rejected == 1 and np.isnan(nothing.lat)
    one = fuse_fixes([LAT0], [LON0], [[[4.0, 0.0], [0.0, 1.0]]], common_sigma_m=1.0)
    assert (one.lat, one.lon) == pytest.approx((LAT0, LON0), abs=1e-12)
    assert one.n_used == 1
    assert one.sigma_m == pytest.approx(np.sqrt(5.0))
    singular = fuse_fixes([LAT0, LAT0], [LON0, LON0], np.zeros((2, 2, 2)))
    assert singular.n_used == 0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=1, max_size=30))
def test_fused_fix_lies_within_the_fixes(points: list[tuple[float, float]]) -> None:
    pts = np.array(points)
    cov = np.broadcast_to(np.eye(2), (len(pts), 2, 2)).copy()
    fused = fuse_fixes(*_to_latlon(pts[:, 0], pts[:, 1]), cov)
    n, e = _offset(fused.lat, fused.lon)
    assert pts[:, 0].min() - 1e-3 <= n <= pts[:, 0].max() + 1e-3
    assert pts[:, 1].min() - 1e-3 <= e <= pts[:, 1].max() + 1e-3
    assert fused.n_used >= 1 and np.isfinite(fused.sigma_m)
