"""Self-calibration: fitting the camera biases to stationary targets of unknown position.

Every confirmed person who stays still while the drone moves and turns is a calibration
target: with wrong biases the fixes taken from several headings scatter around the truth, with
the right ones they close in. `fit_self_calibration` is one joint robust least-squares fit
(scipy's trust-region reflective solver, soft-L1 loss) of each target's north/east position and
the shared corrections of `Calibration`. The residuals are the fixes' north/east offsets (m)
from their target; the bias columns of the Jacobian are central differences of the camera
model, the target columns are exact (−1).

A fit only means something when the poses separate the biases from the target positions (one
heading, or a nadir-only hover over the target, cannot): `observability` refuses a fit whose
column-scaled Jacobian is ill-conditioned (`MAX_CONDITION`), whose standard error of a bias is
too large (`MAX_STDERR`), or which has too few residuals for its unknowns (`MIN_DOF`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
import pymap3d

from sard.geo.calibrate import BOUNDS, LOST_FIX_RESIDUAL_M, PARAMETERS, _subset, target_residuals
from sard.geo.frames import BoolArray, FloatArray
from sard.geo.observations import Calibration, Observations

DEFAULT_FIT = ("gimbal_pitch_bias_deg", "heading_bias_deg")
"""Pitch and heading; the altitude scale only when asked (it trades against the pitch)."""

LOSS_SCALE_M = 1.0
"""Soft-L1 scale (m): residuals beyond about this weigh linearly, not quadratically."""

MAX_CONDITION = 1.0e3
"""Largest condition number of the column-scaled, robustly weighted Jacobian that is fitted."""

MAX_STDERR = {"gimbal_pitch_bias_deg": 2.0, "heading_bias_deg": 2.0, "alt_scale": 0.05}
"""Largest standard error (°, °, ratio) a fitted parameter may have for the fit to be kept."""

MIN_RESIDUAL_SCALE_M = 0.05
"""Floor of the residual scale in the standard errors: exact (synthetic) fixes still carry the
pixel rounding, and a zero scale would call a degenerate fit determined."""

MIN_DOF = 6
"""Fewest residuals (two per fix) beyond the number of unknowns."""

MIN_FIXES_PER_TARGET = 3
"""A target seen fewer times than this is left out of the fit."""

MAX_EVALUATIONS = 200
"""Solver iterations at most (each costs 1 + 2·len(fit) evaluations of every fix)."""

_STEP = {"gimbal_pitch_bias_deg": 1e-3, "heading_bias_deg": 1e-3, "alt_scale": 1e-5}
"""Central-difference steps of the bias columns of the Jacobian."""


class UnobservableError(ValueError):
    """The poses cannot separate the biases: the one-line reason."""


@dataclass(frozen=True, slots=True)
class SelfTarget:
    """One stationary target: its fitted position and its fixes' scatter (RMS m) about it."""

    name: str
    n: int
    lat: float
    lon: float
    scatter_before_m: float
    scatter_after_m: float


@dataclass(frozen=True, slots=True)
class SelfCalibrationResult:
    """A kept fit: corrections, their standard errors, the targets, and the fit's diagnostics."""

    calibration: Calibration
    fit: tuple[str, ...]
    stderr: dict[str, float]
    targets: list[SelfTarget]
    used: BoolArray
    condition: float
    residual_scale_m: float
    success: bool
    message: str


def fit_self_calibration(
    obs: Observations,
    groups: Sequence[str],
    *,
    fit: Sequence[str] = DEFAULT_FIT,
    start: Calibration | None = None,
    target_height_m: float = 0.0,
) -> SelfCalibrationResult:
    """Fit ``fit`` and one position per distinct value of ``groups`` (one per row).

    Raises `UnobservableError` when the poses cannot separate the biases, `ValueError` when
    ``fit`` names an unknown parameter or nothing is usable.
    """
    fit = tuple(fit)
    unknown = [p for p in fit if p not in PARAMETERS]
    if unknown or not fit or len(set(fit)) != len(fit):
        raise ValueError(f"fit must name some of {', '.join(PARAMETERS)}; got {list(fit)}")
    start = start or Calibration()
    names = np.asarray(list(groups), dtype=object)
    if len(names) != len(obs):
        raise ValueError("one group name per row is needed")
    first = obs.fixes(calibration=start, target_height_m=target_height_m)
    used = first.ok.copy()
    order = list(dict.fromkeys(names[used].tolist()))
    for name in order:
        if int((used & (names == name)).sum()) < MIN_FIXES_PER_TARGET:
            used &= names != name
    order = [n for n in order if (used & (names == n)).any()]
    if not order:
        raise UnobservableError(
            f"no target has {MIN_FIXES_PER_TARGET} or more usable fixes to calibrate on"
        )
    idx = np.flatnonzero(used)
    sub = _subset(obs, idx)
    k_of = {name: k for k, name in enumerate(order)}
    target_idx = np.array([k_of[n] for n in names[idx]], dtype=np.intp)
    # Each target's reference point: the centroid of its uncalibrated fixes.
    ref_lat = np.array([first.est_lat[idx][target_idx == k].mean() for k in range(len(order))])
    ref_lon = np.array([first.est_lon[idx][target_idx == k].mean() for k in range(len(order))])
    m, nb, nt = len(idx), len(fit), len(order)
    n_unknowns = nb + 2 * nt
    if 2 * m - n_unknowns < MIN_DOF:
        raise UnobservableError(
            f"too few fixes: {m} fixes of {nt} target(s) give {2 * m} residuals for "
            f"{n_unknowns} unknowns; at least {MIN_DOF} more residuals than unknowns are needed"
        )

    def calib(b: npt.NDArray[np.float64]) -> Calibration:
        return replace(start, **{p: float(v) for p, v in zip(fit, b, strict=True)})

    def offsets(b: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        fixes = sub.fixes(calibration=calib(b), target_height_m=target_height_m)
        north, east = target_residuals(fixes, ref_lat[target_idx], ref_lon[target_idx])
        out = np.concatenate([north, east])
        return np.where(np.isfinite(out), out, LOST_FIX_RESIDUAL_M)

    def residuals(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        tn, te = x[nb : nb + nt], x[nb + nt :]
        out: npt.NDArray[np.float64] = offsets(x[:nb]) - np.concatenate(
            [tn[target_idx], te[target_idx]]
        )
        return out

    target_cols = np.zeros((2 * m, 2 * nt))
    target_cols[np.arange(m), target_idx] = -1.0
    target_cols[m + np.arange(m), nt + target_idx] = -1.0

    def jacobian(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        cols = []
        for j, p in enumerate(fit):
            h = np.zeros(nb)
            h[j] = _STEP[p]
            cols.append((offsets(x[:nb] + h) - offsets(x[:nb] - h)) / (2 * _STEP[p]))
        return np.column_stack([*cols, target_cols])

    # scipy.optimize takes ~1 s to import: only calibration needs it, not every fix.
    from scipy.optimize import least_squares

    b0 = np.array([getattr(start, p) for p in fit], dtype=np.float64)
    lo = np.concatenate([[BOUNDS[p][0] for p in fit], np.full(2 * nt, -np.inf)])
    hi = np.concatenate([[BOUNDS[p][1] for p in fit], np.full(2 * nt, np.inf)])
    x0 = np.concatenate([np.clip(b0, lo[:nb], hi[:nb]), np.zeros(2 * nt)])
    # The geometry decides observability: a degenerate one is refused before the solver
    # wanders along its flat valley (and checked again at the solution).
    condition0, _, _ = _covariance(jacobian(x0), residuals(x0), 2 * m - n_unknowns)
    observability(condition0, {p: 0.0 for p in fit})
    sol = least_squares(
        residuals,
        x0,
        jac=jacobian,
        bounds=(lo, hi),
        loss="soft_l1",
        f_scale=LOSS_SCALE_M,
        max_nfev=MAX_EVALUATIONS,
    )
    r = residuals(sol.x)
    jac = jacobian(sol.x)
    condition, stderr_all, scale = _covariance(jac, r, 2 * m - n_unknowns)
    stderr = {p: float(stderr_all[j]) for j, p in enumerate(fit)}
    observability(condition, stderr)

    cal = calib(sol.x[:nb])
    before, after = offsets(x0[:nb]), r
    targets = []
    for k, name in enumerate(order):
        sel = np.concatenate([target_idx == k, target_idx == k])
        t_lat, t_lon, _ = pymap3d.ned2geodetic(
            sol.x[nb + k], sol.x[nb + nt + k], 0.0, ref_lat[k], ref_lon[k], 0.0
        )
        b = before[sel].reshape(2, -1)
        b = b - b.mean(axis=1, keepdims=True)
        targets.append(
            SelfTarget(
                name=str(name),
                n=int((target_idx == k).sum()),
                lat=float(t_lat),
                lon=float(t_lon),
                scatter_before_m=_rms(b),
                scatter_after_m=_rms(after[sel].reshape(2, -1)),
            )
        )
    return SelfCalibrationResult(
        calibration=cal,
        fit=fit,
        stderr=stderr,
        targets=targets,
        used=used,
        condition=condition,
        residual_scale_m=scale,
        success=bool(sol.success),
        message=str(sol.message),
    )


def observability(condition: float, stderr: dict[str, float]) -> None:
    """Raise `UnobservableError` (the reason) when the fit cannot separate the biases."""
    if not np.isfinite(condition) or condition > MAX_CONDITION:
        raise UnobservableError(
            f"the poses cannot separate {', '.join(stderr)} from the target positions "
            f"(condition number {condition:.3g} > {MAX_CONDITION:g}): fly several headings "
            "and view angles around the target"
        )
    for p, se in stderr.items():
        if not np.isfinite(se) or se > MAX_STDERR[p]:
            raise UnobservableError(
                f"{p} is not determined: standard error {se:.3g} > {MAX_STDERR[p]:g}; "
                "more fixes from more headings are needed"
            )


def _covariance(
    jac: npt.NDArray[np.float64], r: npt.NDArray[np.float64], dof: int
) -> tuple[float, FloatArray, float]:
    """Condition number, standard errors and residual scale of the robust (IRLS) fit.

    Weights are the soft-L1 loss's ``ρ'(z) = 1/√(1+z)``; the covariance is
    ``s²·(JᵀWJ)⁻¹`` with ``s² = max(Σwr²/dof, MIN_RESIDUAL_SCALE_M²)``.
    """
    z = (r / LOSS_SCALE_M) ** 2
    w = 1.0 / np.sqrt(1.0 + z)
    jw = jac * np.sqrt(w)[:, None]
    norms = np.linalg.norm(jw, axis=0)
    if not np.all(norms > 0):
        return float("inf"), np.full(jac.shape[1], np.inf), float("nan")
    s2 = max(float(np.sum(w * r * r) / max(dof, 1)), MIN_RESIDUAL_SCALE_M**2)
    sv = np.linalg.svd(jw / norms, compute_uv=False)
    condition = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    try:
        cov = s2 * np.linalg.inv(jw.T @ jw)
    except np.linalg.LinAlgError:
        return condition, np.full(jac.shape[1], np.inf), float(np.sqrt(s2))
    return condition, np.sqrt(np.abs(np.diag(cov))), float(np.sqrt(s2))


def _rms(a: npt.NDArray[np.float64]) -> float:
    """RMS horizontal distance of (2, n) north/east offsets."""
    return float(np.sqrt(np.mean(np.sum(a * a, axis=0)))) if a.size else float("nan")
