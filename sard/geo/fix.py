"""`ground_fix`: pixels + pose → WGS84 fixes with a covariance and a status per fix.

Vectorised over N fixes; scalars broadcast. A fix that cannot be trusted gets a status and a
reason, never a wild coordinate: ``invalid`` for non-finite or out-of-range input,
``no_intersection`` for a ray at or above the horizon or meeting the ground beyond
``max_range_m``. Bad fixes do not stop the others.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt
import pymap3d

from sard.geo.camera import intersect_ground, ray_directions
from sard.geo.frames import ArrayLike, BoolArray, FloatArray, Orientation
from sard.geo.intrinsics import Intrinsics
from sard.geo.paper import paper_latlon, paper_offsets
from sard.geo.uncertainty import (
    NoiseModel,
    camera_covariance,
    major_sigma,
    paper_covariance,
    timing_covariance,
)

Method = Literal["camera", "paper"]

STATUS_OK = 0
STATUS_NO_INTERSECTION = 1
STATUS_INVALID = 2
STATUS_NAMES = {
    STATUS_OK: "ok",
    STATUS_NO_INTERSECTION: "no_intersection",
    STATUS_INVALID: "invalid",
}


@dataclass(frozen=True, slots=True)
class Fixes:
    """N ground fixes. Where ``status != STATUS_OK`` the numbers are NaN and ``reason`` says why."""

    est_lat: FloatArray
    est_lon: FloatArray
    north_m: FloatArray
    east_m: FloatArray
    sigma_m: FloatArray
    cov: FloatArray
    """(N, 2, 2) covariance of (north, east) in m²."""
    status: npt.NDArray[np.int8]
    reason: npt.NDArray[np.object_]
    """Human-readable reason ('' when ok)."""
    terrain: npt.NDArray[np.object_] | None = None
    """Terrain source per fix (``dem``, ``flat-home``, ``flat-configured``: `sard.geo.terrain`);
    None where the caller did not say (a bare `ground_fix`)."""
    ground_alt_m: FloatArray | None = None
    """Terrain height at each fix (the DEM's vertical datum, m); NaN where unknown."""

    def __len__(self) -> int:
        return len(self.status)

    @property
    def ok(self) -> BoolArray:
        """Mask of the fixes with a position."""
        ok: BoolArray = self.status == STATUS_OK
        return ok

    def status_text(self) -> list[str]:
        """The CSV status per fix: ``ok``, ``no_intersection`` or ``invalid: <reason>``."""
        out = []
        for code, why in zip(self.status.tolist(), self.reason.tolist(), strict=True):
            out.append(f"invalid: {why}" if code == STATUS_INVALID else STATUS_NAMES[code])
        return out


def with_timing(
    fixes: Fixes, *, velocity_ne: tuple[float, float], turn_rate_dps: float, sigma_t_s: float
) -> Fixes:
    """``fixes`` with the frame-time term (`timing_covariance`) added to each good fix's
    covariance and ``sigma_m``; unchanged when nothing moves or the time is exact."""
    still = velocity_ne == (0.0, 0.0) and turn_rate_dps == 0.0
    good = fixes.ok
    if still or sigma_t_s == 0.0 or not good.any():
        return fixes
    cov = fixes.cov.copy()
    cov[good] += timing_covariance(
        fixes.north_m[good], fixes.east_m[good],
        velocity_ne=velocity_ne, turn_rate_dps=turn_rate_dps, sigma_t_s=sigma_t_s,
    )  # fmt: skip
    sigma = fixes.sigma_m.copy()
    sigma[good] = major_sigma(cov[good])
    return replace(fixes, cov=cov, sigma_m=sigma)


def _f64(x: ArrayLike, n: int) -> FloatArray:
    return np.broadcast_to(np.atleast_1d(np.asarray(x, dtype=np.float64)), (n,)).copy()


def ground_fix(
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    u: ArrayLike,
    v: ArrayLike,
    *,
    orientation: Orientation,
    intrinsics: Intrinsics,
    method: Method = "camera",
    target_height_m: ArrayLike = 0.0,
    alt_scale: float = 1.0,
    max_range_m: float = 2000.0,
    noise: NoiseModel | None = None,
) -> Fixes:
    """Geolocate N pixels.

    ``lat_deg``/``lon_deg``: the camera's WGS84 position; ``alt_m``: its height above the
    ground under the target (see `sard.geo.datum`), scaled by ``alt_scale`` (calibration);
    ``u``/``v``: the anchor pixel; ``target_height_m``: the anchor's height above the ground
    (0 for a box's bottom-centre, ~0.9 m for a standing person's box centre); ``orientation``:
    mount → NED per fix; ``method``: ``camera`` (exact ray cast, pymap3d WGS84) or ``paper``
    (the seed's formula with its circumference constant, using the orientation's heading and
    pitch only). Returns `Fixes`; north/east are the offsets from the camera (m).
    """
    noise = noise or NoiseModel()
    inputs = (lat_deg, lon_deg, alt_m, u, v, target_height_m)
    arrays = [np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in inputs]
    n = max(len(orientation), *(a.size for a in arrays))
    lat, lon, alt, ua, va, th = (_f64(a, n) for a in arrays)
    rot = np.broadcast_to(orientation.matrix, (n, 3, 3))
    height = alt * alt_scale - th
    ins = intrinsics
    fx, fy = _f64(ins.fx, n), _f64(ins.fy, n)

    status = np.zeros(n, dtype=np.int8)
    reason = np.full(n, "", dtype=object)

    def flag(mask: BoolArray, code: int, why: str) -> None:
        sel = mask & (status == STATUS_OK)
        status[sel] = code
        reason[sel] = why

    finite = (
        np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt) & np.isfinite(ua) & np.isfinite(va)
        & np.isfinite(th) & np.isfinite(rot).all(axis=(1, 2))
    )  # fmt: skip
    cam_ok = np.ones(n, dtype=bool)
    for a in (ins.fx, ins.fy, ins.ppx, ins.ppy, ins.width, ins.height):
        cam_ok &= _f64(np.isfinite(a), n).astype(bool)
    flag(~finite, STATUS_INVALID, "non-finite input")
    flag(~cam_ok, STATUS_INVALID, "non-finite camera intrinsics")
    with np.errstate(invalid="ignore"):
        flag(np.abs(lat) > 90, STATUS_INVALID, "|lat| > 90")
        flag(np.abs(lon) > 180, STATUS_INVALID, "|lon| > 180")
        flag(alt <= 0, STATUS_INVALID, "alt_m <= 0")
        flag(
            ~((_f64(ins.width, n) > 0) & (_f64(ins.height, n) > 0) & (fx > 0) & (fy > 0)),
            STATUS_INVALID,
            "image size and focal length must be > 0",
        )
        flag(~ins.contains(ua, va), STATUS_INVALID, "pixel outside the image")
        flag(height <= 0, STATUS_INVALID, "target plane at or above the camera")

    good = status == STATUS_OK
    north = np.full(n, np.nan)
    east = np.full(n, np.nan)
    cov = np.full((n, 2, 2), np.nan)
    idx = np.flatnonzero(good)
    if idx.size:
        sub = Orientation(rot[idx])
        sub_ins = _subset(ins, idx, n)
        if method == "camera":
            d = ray_directions(sub_ins, ua[idx], va[idx], sub)
            nn, ee, hit = intersect_ground(d, height[idx])
            c = np.full((idx.size, 2, 2), np.nan)
            if hit.any():
                c[hit] = camera_covariance(
                    d[hit],
                    height[idx][hit],
                    mount_to_ned=sub.matrix[hit],
                    fx=fx[idx][hit],
                    fy=fy[idx][hit],
                    noise=noise,
                    dheight_dalt=alt_scale,
                )
        elif method == "paper":
            x, y = sub_ins.normalise(ua[idx], va[idx])
            pitch = sub.pitch_deg
            heading = sub.heading_deg
            hit = pitch < -MIN_PAPER_DEPRESSION_DEG
            with np.errstate(invalid="ignore", divide="ignore"):
                nn, ee = paper_offsets(height[idx], x, y, heading, pitch)
                c = paper_covariance(
                    height[idx],
                    x,
                    y,
                    heading_deg=heading,
                    pitch_deg=pitch,
                    fx=fx[idx],
                    fy=fy[idx],
                    noise=noise,
                    dheight_dalt=alt_scale,
                )
        else:
            raise ValueError(f"method must be 'camera' or 'paper', got {method!r}")
        flag(_scatter(~hit, idx, n), STATUS_NO_INTERSECTION, "ray at or above the horizon")
        north[idx], east[idx], cov[idx] = nn, ee, c
        with np.errstate(invalid="ignore"):
            far = ~(np.hypot(north, east) <= max_range_m)
        flag(far, STATUS_NO_INTERSECTION, f"beyond max_range_m ({max_range_m:g} m)")

    good = status == STATUS_OK
    est_lat = np.full(n, np.nan)
    est_lon = np.full(n, np.nan)
    north[~good] = east[~good] = np.nan
    cov[~good] = np.nan
    if good.any():
        if method == "paper":
            la, lo = paper_latlon(lat[good], lon[good], north[good], east[good])
        else:
            # From the camera at its height down to the target's plane: at height 0 the
            # tangent plane's offset maps to an arc short by height/R (6 m at 6 km over 6 km).
            camera_h = alt[good] * alt_scale
            la, lo, _ = pymap3d.ned2geodetic(
                north[good], east[good], height[good], lat[good], lon[good], camera_h
            )
        est_lat[good], est_lon[good] = la, lo
    sigma = np.full(n, np.nan)
    if good.any():
        sigma[good] = major_sigma(cov[good])
    return Fixes(est_lat, est_lon, north, east, sigma, cov, status, reason)


MIN_PAPER_DEPRESSION_DEG = 1e-6
"""The paper's forward shift h·tan(90° + p) is infinite for a level camera (p = 0)."""


def _scatter(mask: BoolArray, idx: npt.NDArray[np.intp], n: int) -> BoolArray:
    out = np.zeros(n, dtype=bool)
    out[idx] = mask
    return out


def _subset(ins: Intrinsics, idx: npt.NDArray[np.intp], n: int) -> Intrinsics:
    if ins.distortion:
        return ins

    def pick(a: FloatArray) -> FloatArray:
        return _f64(a, n)[idx]

    return Intrinsics(
        pick(ins.fx), pick(ins.fy), pick(ins.ppx), pick(ins.ppy), pick(ins.width), pick(ins.height)
    )
