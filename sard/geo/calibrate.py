"""Fitting the camera's gimbal-pitch bias, heading bias and altitude scale to a known target.

Fly over (or around) a surveyed point, record fixes of it, and least-squares the three
corrections of `Calibration` so that the ``camera`` fixes land on it (scipy's trust-region
reflective solver, bounded to the `[camera]` section's limits). Errors are horizontal
distances on the WGS84 ellipsoid (pymap3d). Fitting and scoring on the same rows flatters the
result, so `cross_validate` refits with each group (e.g. a flight) held out and scores it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
import pymap3d

from sard.geo.fix import Fixes
from sard.geo.frames import ArrayLike, BoolArray, FloatArray
from sard.geo.intrinsics import Intrinsics
from sard.geo.observations import Calibration, Observations

PARAMETERS = ("gimbal_pitch_bias_deg", "heading_bias_deg", "alt_scale")
BOUNDS = {
    "gimbal_pitch_bias_deg": (-30.0, 30.0),
    "heading_bias_deg": (-30.0, 30.0),
    "alt_scale": (0.5 + 1e-9, 2.0),
}
"""The `[camera]` section's bounds, so a fit can always be written to the config."""

LOST_FIX_RESIDUAL_M = 1000.0
"""Residual of a fix that a trial calibration loses (e.g. pushed above the horizon)."""


@dataclass(frozen=True, slots=True)
class CalibrationResult:
    """A fit: the corrections, and the per-row errors (m) before and after on the fit rows."""

    calibration: Calibration
    errors_before: FloatArray
    errors_after: FloatArray
    used: BoolArray
    success: bool
    message: str


@dataclass(frozen=True, slots=True)
class HoldoutResult:
    """One cross-validation fold: fitted without ``group``, scored on it."""

    group: str
    n: int
    calibration: Calibration
    mean_before_m: float
    mean_after_m: float
    max_after_m: float


def target_residuals(
    fixes: Fixes, target_lat: ArrayLike, target_lon: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """North/east (m) of each fix from its target (NaN where the fix failed)."""
    good = fixes.ok
    north = np.full(len(fixes), np.nan)
    east = np.full(len(fixes), np.nan)
    if good.any():
        tl = np.broadcast_to(np.asarray(target_lat, dtype=np.float64), (len(fixes),))[good]
        to = np.broadcast_to(np.asarray(target_lon, dtype=np.float64), (len(fixes),))[good]
        n, e, _ = pymap3d.geodetic2ned(fixes.est_lat[good], fixes.est_lon[good], 0.0, tl, to, 0.0)
        north[good], east[good] = n, e
    return north, east


def target_errors(
    obs: Observations,
    target_lat: ArrayLike,
    target_lon: ArrayLike,
    calibration: Calibration | None = None,
    *,
    target_height_m: float = 0.0,
) -> FloatArray:
    """Horizontal error (m) of each row's ``camera`` fix from the target (NaN if it failed)."""
    fixes = obs.fixes(calibration=calibration, target_height_m=target_height_m)
    n, e = target_residuals(fixes, target_lat, target_lon)
    return np.hypot(n, e)


def fit_calibration(
    obs: Observations,
    target_lat: ArrayLike,
    target_lon: ArrayLike,
    *,
    fit: Sequence[str] = PARAMETERS,
    start: Calibration | None = None,
    rows: BoolArray | None = None,
    target_height_m: float = 0.0,
) -> CalibrationResult:
    """Least-squares the parameters named in ``fit`` (others stay at ``start``'s values).

    ``rows`` selects the rows to fit on (default: all rows whose uncalibrated fix is ok).
    """
    unknown = [p for p in fit if p not in PARAMETERS]
    if unknown or not fit:
        raise ValueError(f"fit must name some of {', '.join(PARAMETERS)}; got {list(fit)}")
    start = start or Calibration()
    n = len(obs)
    t_lat = np.broadcast_to(np.asarray(target_lat, dtype=np.float64), (n,))
    t_lon = np.broadcast_to(np.asarray(target_lon, dtype=np.float64), (n,))
    before = target_errors(obs, t_lat, t_lon, start, target_height_m=target_height_m)
    used = np.isfinite(before) & np.isfinite(t_lat) & np.isfinite(t_lon)
    if rows is not None:
        used &= rows
    if not used.any():
        raise ValueError("no usable observation to calibrate on")
    sub = _subset(obs, np.flatnonzero(used))
    tl, to = t_lat[used], t_lon[used]

    def calib(x: npt.NDArray[np.float64]) -> Calibration:
        return replace(start, **{p: float(v) for p, v in zip(fit, x, strict=True)})

    def residuals(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        fixes = sub.fixes(calibration=calib(x), target_height_m=target_height_m)
        north, east = target_residuals(fixes, tl, to)
        out = np.concatenate([north, east])
        return np.where(np.isfinite(out), out, LOST_FIX_RESIDUAL_M)

    # scipy.optimize takes ~1 s to import: only calibration needs it, not every fix.
    from scipy.optimize import least_squares

    x0 = np.array([getattr(start, p) for p in fit], dtype=np.float64)
    lo = np.array([BOUNDS[p][0] for p in fit])
    hi = np.array([BOUNDS[p][1] for p in fit])
    sol = least_squares(residuals, np.clip(x0, lo, hi), bounds=(lo, hi), x_scale=1.0)
    cal = calib(sol.x)
    after = target_errors(obs, t_lat, t_lon, cal, target_height_m=target_height_m)
    return CalibrationResult(cal, before, after, used, bool(sol.success), str(sol.message))


def cross_validate(
    obs: Observations,
    target_lat: ArrayLike,
    target_lon: ArrayLike,
    groups: Sequence[str],
    *,
    fit: Sequence[str] = PARAMETERS,
    target_height_m: float = 0.0,
) -> list[HoldoutResult]:
    """Leave-one-group-out: fit on every other group, score the held-out one."""
    g = np.asarray(list(groups), dtype=object)
    out = []
    for name in dict.fromkeys(g.tolist()):
        held = g == name
        if held.all():
            continue
        res = fit_calibration(
            obs, target_lat, target_lon, fit=fit, rows=~held, target_height_m=target_height_m
        )
        before, after = res.errors_before[held], res.errors_after[held]
        ok = np.isfinite(before) & np.isfinite(after)
        out.append(
            HoldoutResult(
                group=str(name),
                n=int(ok.sum()),
                calibration=res.calibration,
                mean_before_m=float(np.mean(before[ok])) if ok.any() else float("nan"),
                mean_after_m=float(np.mean(after[ok])) if ok.any() else float("nan"),
                max_after_m=float(np.max(after[ok])) if ok.any() else float("nan"),
            )
        )
    return out


def _subset(obs: Observations, idx: npt.NDArray[np.intp]) -> Observations:
    ins = obs.intrinsics
    n = len(obs)
    return Observations(
        values={k: v[idx] for k, v in obs.values.items()},
        gimbal_body=obs.gimbal_body[idx],
        intrinsics=ins if ins.distortion else _pick_intrinsics(ins, idx, n),
        track=None if obs.track is None else [obs.track[i] for i in idx],
        row_error=obs.row_error[idx],
    )


def _pick_intrinsics(ins: Intrinsics, idx: npt.NDArray[np.intp], n: int) -> Intrinsics:
    def pick(a: FloatArray) -> FloatArray:
        return np.broadcast_to(a, (n,))[idx].copy()

    return Intrinsics(
        pick(ins.fx), pick(ins.fy), pick(ins.ppx), pick(ins.ppy), pick(ins.width), pick(ins.height)
    )
