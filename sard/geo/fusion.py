"""Fusing one track's fixes into one position: inverse-covariance weighted mean with a gate.

Start at the coordinate-wise median (robust to a minority of wild fixes). Each fix's
covariance ``Σᵢ`` is its own model; when the fixes scatter more than the models say (a bias
that turns with the heading draws a ring around the target, a calibration is off), an excess
isotropic variance τ² is added to every fix — the random-effects model of meta-analysis —
so that the χ² of the kept fixes matches its degrees of freedom; this keeps the weights honest
instead of trusting a covariance model the data contradict. Fixes whose squared Mahalanobis
distance (with τ²) exceeds the χ²(2 dof) gate are rejected; repeat until the kept set is stable.
The fused covariance is ``(Σ (Σᵢ + τ²I)⁻¹)⁻¹`` plus an optional error common to every fix
(a GPS or calibration bias does not average out over frames).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pymap3d

from sard.geo.frames import ArrayLike, BoolArray, FloatArray
from sard.geo.uncertainty import major_sigma

GATE_CHI2_99 = 9.2103
"""χ²(2 dof) at 99 %: a fix further than this (squared Mahalanobis) is an outlier."""

CHI2_MEDIAN_2DOF = 1.3863
"""Median of χ²(2 dof) = 2·ln 2: the reference of the robust starting τ²."""


@dataclass(frozen=True, slots=True)
class FusedFix:
    """One track's fused position; NaN with ``n_used == 0`` when there was no usable fix."""

    lat: float
    lon: float
    sigma_m: float
    cov: FloatArray
    """2×2 covariance of (north, east), m²."""
    n_used: int
    n_rejected: int
    tau_m: float = 0.0
    """Excess per-fix scatter the covariances did not explain (m, 1-σ per axis)."""


def _inv2(c: FloatArray) -> FloatArray:
    a, b, d = c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]
    det = a * d - b * b
    out = np.empty_like(c)
    out[:, 0, 0], out[:, 1, 1] = d / det, a / det
    out[:, 0, 1] = out[:, 1, 0] = -b / det
    return out


def _weighted_mean(p: FloatArray, w: FloatArray) -> FloatArray:
    out: FloatArray = np.linalg.solve(w.sum(axis=0), np.einsum("nij,nj->i", w, p))
    return out


def _d2(p: FloatArray, est: FloatArray, w: FloatArray) -> FloatArray:
    r = p - est
    out: FloatArray = np.einsum("ni,nij,nj->n", r, w, r)
    return out


def _solve_tau2(f: Callable[[float], float], target: float, hi: float) -> float:
    """Smallest τ² ≥ 0 with ``f(τ²) <= target`` for a decreasing ``f`` (bisection)."""
    if f(0.0) <= target:
        return 0.0
    lo = 0.0
    while f(hi) > target and hi < 1e12:
        hi *= 4
    for _ in range(60):
        mid = (lo + hi) / 2
        if f(mid) > target:
            lo = mid
        else:
            hi = mid
    return hi


def fuse_fixes(
    est_lat: ArrayLike,
    est_lon: ArrayLike,
    cov: ArrayLike,
    *,
    gate_chi2: float = GATE_CHI2_99,
    common_sigma_m: float = 0.0,
    max_iter: int = 20,
) -> FusedFix:
    """Fuse fixes (lat/lon in degrees, (N, 2, 2) north/east covariances in m²).

    Non-finite fixes (failed ones) are ignored and counted as rejected, like gated outliers.
    """
    lat = np.atleast_1d(np.asarray(est_lat, dtype=np.float64))
    lon = np.atleast_1d(np.asarray(est_lon, dtype=np.float64))
    c = np.asarray(cov, dtype=np.float64).reshape(-1, 2, 2)
    det = c[:, 0, 0] * c[:, 1, 1] - c[:, 0, 1] ** 2
    with np.errstate(invalid="ignore"):
        usable = (
            np.isfinite(lat) & np.isfinite(lon) & np.isfinite(c).all(axis=(1, 2))
            & (c[:, 0, 0] > 0) & (det > 0)
        )  # fmt: skip
    n_total = len(lat)
    if not usable.any():
        nan = float("nan")
        return FusedFix(nan, nan, nan, np.full((2, 2), np.nan), 0, n_total, nan)
    lat, lon, c = lat[usable], lon[usable], c[usable]
    lat0, lon0 = float(np.median(lat)), float(np.median(lon))
    n_, e_, _ = pymap3d.geodetic2ned(lat, lon, 0.0, lat0, lon0, 0.0)
    p = np.stack([np.atleast_1d(n_), np.atleast_1d(e_)], axis=-1)
    eye = np.eye(2)
    scale_hint = float(np.mean(c[:, 0, 0] + c[:, 1, 1]))

    def weights(tau2: float, sel: BoolArray) -> FloatArray:
        return _inv2(c[sel] + tau2 * eye)

    # Robust start: the median, and the τ² that makes the median d² that of χ²(2).
    est = np.median(p, axis=0)
    everyone = np.ones(len(p), dtype=bool)
    tau2 = _solve_tau2(
        lambda t: float(np.median(_d2(p, est, weights(t, everyone)))), CHI2_MEDIAN_2DOF, scale_hint
    )
    keep = everyone
    for _ in range(max_iter):
        new_keep = _d2(p, est, weights(tau2, everyone)) <= gate_chi2
        if not new_keep.any():
            new_keep = everyone
        k = int(new_keep.sum())
        if k > 1:

            def chi2(t: float, sel: BoolArray = new_keep) -> float:
                w = weights(t, sel)
                return float(_d2(p[sel], _weighted_mean(p[sel], w), w).sum())

            tau2 = _solve_tau2(chi2, 2.0 * (k - 1), scale_hint)
        est = _weighted_mean(p[new_keep], weights(tau2, new_keep))
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    k = int(keep.sum())
    fused_cov = np.linalg.inv(weights(tau2, keep).sum(axis=0)) + eye * common_sigma_m**2
    la, lo, _ = pymap3d.ned2geodetic(est[0], est[1], 0.0, lat0, lon0, 0.0)
    sigma = float(major_sigma(fused_cov[None])[0])
    return FusedFix(float(la), float(lo), sigma, fused_cov, k, n_total - k, float(np.sqrt(tau2)))


SCATTER_Z = 3.0902
"""Standard-normal quantile of the scatter test's 99.9 % (one false alarm in a thousand tracks)."""

SCATTER_MIN_RATIO = 4.0
"""The scatter alarm also needs χ²/dof above this: fixes spread over twice their claimed 1-σ."""

SCATTER_MIN_FIXES = 5
"""Fewer fixes than this are never flagged (too few to tell a ring from noise)."""


@dataclass(frozen=True, slots=True)
class Scatter:
    """The χ² of a track's fixes about its fused fix, with their own covariances."""

    chi2: float
    dof: int
    threshold: float

    @property
    def ratio(self) -> float:
        """χ²/dof: 1 when the fixes scatter as their covariances say."""
        return self.chi2 / self.dof if self.dof else float("nan")

    @property
    def disagree(self) -> bool:
        """The fixes scatter far beyond their ``sigma_m``: a heading, gimbal or time offset."""
        return self.dof >= 2 * (SCATTER_MIN_FIXES - 1) and self.chi2 > self.threshold


def chi2_quantile(dof: int, z: float = SCATTER_Z) -> float:
    """χ²(dof) quantile by Wilson–Hilferty (within 1.5 % for dof ≥ 4; no scipy.stats import)."""
    k = float(dof)
    c = 2.0 / (9.0 * k)
    return k * (1.0 - c + z * math.sqrt(c)) ** 3


def scatter_test(
    est_lat: ArrayLike,
    est_lon: ArrayLike,
    cov: ArrayLike,
    lat: float,
    lon: float,
    *,
    common_sigma_m: float = 0.0,
) -> Scatter:
    """Are the fixes (degrees, (N, 2, 2) m²) about the fused ``lat, lon`` as close as they say?

    χ² = Σ dᵢᵀ(Σᵢ − c²I)⁻¹dᵢ over 2(N − 1) dof, where ``c = common_sigma_m`` is the part of
    each covariance shared by every fix of a track (the GPS error drifts over minutes: it moves
    the fixes together, it does not scatter them). Flagged when χ² exceeds both its 99.9 %
    quantile and `SCATTER_MIN_RATIO`·dof.
    """
    la = np.atleast_1d(np.asarray(est_lat, dtype=np.float64))
    lo = np.atleast_1d(np.asarray(est_lon, dtype=np.float64))
    c = np.asarray(cov, dtype=np.float64).reshape(-1, 2, 2)
    good = np.isfinite(la) & np.isfinite(lo) & np.isfinite(c).all(axis=(1, 2))
    n = int(good.sum())
    if n < 2 or not (np.isfinite(lat) and np.isfinite(lon)):
        return Scatter(0.0, 0, float("inf"))
    north, east, _ = pymap3d.geodetic2ned(la[good], lo[good], 0.0, lat, lon, 0.0)
    d = np.stack([np.atleast_1d(north), np.atleast_1d(east)], axis=-1)
    # keep the independent part positive definite: at least (5 cm)² per axis
    own = c[good] - np.eye(2) * common_sigma_m**2
    lift = np.maximum(0.0, 0.05**2 - np.linalg.eigvalsh(own)[:, 0])
    own = own + np.eye(2) * lift[:, None, None]
    chi2 = float(_d2(d, np.zeros(2), _inv2(own)).sum())
    dof = 2 * (n - 1)
    return Scatter(chi2, dof, max(chi2_quantile(dof), SCATTER_MIN_RATIO * dof))
