"""`terrain_fix`: `ground_fix` over a DEM, falling back to the flat datum where the DEM ends.

Per pixel: its ray is marched onto the DEM (`sard.geo.raymarch`); where it crosses, the fix is
`ground_fix` on the flat plane through the crossing (the same point, the same validation and
the same covariance at that height), plus the DEM's own vertical error σ_dem mapped through
the grazing angle: σ_dem / tan(grazing) along the ray's horizontal direction, so a fix on a
grazing ray says it is poor. A ray that stays over the DEM to ``max_range_m`` without
meeting it is ``no_intersection``; a ray that leaves the DEM's coverage first (or a camera
with no height in the DEM's datum) gets the flat fix, marked with the flat source.

Terrain sources (the ``terrain`` of each fix, in the CLI's output, alerts and /metrics):
``dem``; ``flat-home`` (``[geo] datum = relative``: flat at the home altitude);
``flat-configured`` (``datum = amsl``: flat at ``ground_elevation_m``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Literal

import numpy as np
import numpy.typing as npt
import pymap3d

from sard.geo.camera import ray_directions
from sard.geo.datum import TerrainProvider
from sard.geo.fix import STATUS_INVALID, STATUS_NO_INTERSECTION, STATUS_OK, Fixes, ground_fix
from sard.geo.frames import ArrayLike, BoolArray, FloatArray, Orientation
from sard.geo.intrinsics import Intrinsics
from sard.geo.raymarch import BELOW, HIT, MISS, march
from sard.geo.uncertainty import NoiseModel, major_sigma

IntArray = npt.NDArray[np.intp]
TerrainSource = Literal["dem", "flat-home", "flat-configured"]


def step_for(resolution_m: float) -> float:
    """March step: half the DEM's post spacing, within 0.5–15 m."""
    return float(min(15.0, max(0.5, resolution_m / 2)))


def flat_fixes(fixes: Fixes, source: TerrainSource, ground_alt_m: float = float("nan")) -> Fixes:
    """Flat fixes marked with their terrain source (and the flat ground's height, if known)."""
    n = len(fixes)
    return replace(
        fixes,
        terrain=np.full(n, source, dtype=object),
        ground_alt_m=np.where(fixes.ok, ground_alt_m, np.nan),
    )


def terrain_fix(
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_dem_m: ArrayLike,
    u: ArrayLike,
    v: ArrayLike,
    *,
    orientation: Orientation,
    intrinsics: Intrinsics,
    terrain: TerrainProvider,
    resolution_m: float,
    dem_sigma_m: float,
    flat_alt_m: ArrayLike,
    flat_source: TerrainSource,
    flat_ground_alt_m: float = float("nan"),
    target_height_m: ArrayLike = 0.0,
    alt_scale: float = 1.0,
    max_range_m: float = 2000.0,
    noise: NoiseModel | None = None,
) -> Fixes:
    """Fixes of N pixels over ``terrain`` (see the module doc).

    ``alt_dem_m``: the camera's height in the DEM's vertical datum (NaN: unknown → flat);
    ``flat_alt_m``: its height above the flat ground for the fallback (`ground_fix`'s
    ``alt_m``); ``flat_ground_alt_m``: that ground's height, reported as ``ground_alt_m``.
    """
    n = max(len(orientation), *(np.size(a) for a in (lat_deg, lon_deg, alt_dem_m, u, v)))

    def f64(x: ArrayLike) -> FloatArray:
        return np.broadcast_to(np.atleast_1d(np.asarray(x, dtype=np.float64)), (n,)).copy()

    lat, lon, alt, ua, va, th = map(f64, (lat_deg, lon_deg, alt_dem_m, u, v, target_height_m))
    flat_alt = f64(flat_alt_m)
    rot = Orientation(np.broadcast_to(orientation.matrix, (n, 3, 3)).copy())

    def fix(alt_m: FloatArray, scale: float = 1.0) -> Fixes:
        return ground_fix(
            lat, lon, alt_m, ua, va, orientation=rot, intrinsics=intrinsics,
            target_height_m=th, alt_scale=scale, max_range_m=max_range_m, noise=noise,
        )  # fmt: skip

    # Pixel, pose and camera checks that do not depend on the height: a height that passes.
    probe = fix(th + 1.0)
    usable = (probe.status != STATUS_INVALID) & np.isfinite(alt)
    hits_alt = np.full(n, np.nan)
    outcome = np.full(n, -1, dtype=np.int8)
    ground_alt = np.full(n, flat_ground_alt_m)
    per_vertical = np.full(n, np.nan)
    drop = np.full(n, np.nan)
    idx = np.flatnonzero(usable)
    if idx.size:
        sub = Orientation(rot.matrix[idx])
        d = ray_directions(_pick(intrinsics, idx, n), ua[idx], va[idx], sub)
        hits = march(
            lat[idx], lon[idx], alt[idx], d, terrain, target_height_m=th[idx],
            max_range_m=max_range_m, step_m=step_for(resolution_m),
        )  # fmt: skip
        outcome[idx] = hits.outcome
        hits_alt[idx] = hits.drop_m + th[idx]
        drop[idx] = hits.drop_m
        ground_alt[idx] = np.where(hits.outcome == HIT, hits.ground_alt_m, flat_ground_alt_m)
        per_vertical[idx] = hits.horizontal_per_vertical
    on_dem = outcome == HIT
    # alt_scale calibrates the autopilot's height above ground: it does not apply to a DEM.
    use_dem = on_dem | (outcome == MISS) | (outcome == BELOW)
    dem = fix(hits_alt)
    flat = fix(flat_alt, alt_scale) if not use_dem.all() else dem
    out = _where(use_dem, dem, flat)
    status, reason = out.status, out.reason
    miss = outcome == MISS
    status[miss] = STATUS_NO_INTERSECTION
    reason[miss] = f"no terrain within max_range_m ({max_range_m:g} m)"
    below = outcome == BELOW
    status[below] = STATUS_INVALID
    reason[below] = "camera at or below the DEM"
    ok_dem = on_dem & (status == STATUS_OK)
    if ok_dem.any():
        # The crossing's own geodetic position, from the camera's, as `ground_fix` does.
        la, lo, _ = pymap3d.ned2geodetic(
            out.north_m[ok_dem], out.east_m[ok_dem], drop[ok_dem],
            lat[ok_dem], lon[ok_dem], alt[ok_dem],
        )  # fmt: skip
        out.est_lat[ok_dem], out.est_lon[ok_dem] = la, lo
        hn = np.stack([out.north_m[ok_dem], out.east_m[ok_dem]], axis=-1)
        unit = hn / np.maximum(np.linalg.norm(hn, axis=-1, keepdims=True), 1e-9)
        shift = (dem_sigma_m * per_vertical[ok_dem])[:, None] * unit
        out.cov[ok_dem] += np.einsum("ni,nj->nij", shift, shift)
        out.sigma_m[ok_dem] = major_sigma(out.cov[ok_dem])
    bad = status != STATUS_OK
    for a in (out.est_lat, out.est_lon, out.north_m, out.east_m, out.sigma_m):
        a[bad] = np.nan
    out.cov[bad] = np.nan
    source = np.where(use_dem, "dem", flat_source).astype(object)
    ground_alt[bad] = np.nan
    return replace(out, terrain=source, ground_alt_m=ground_alt)


def _where(mask: BoolArray, a: Fixes, b: Fixes) -> Fixes:
    return Fixes(
        np.where(mask, a.est_lat, b.est_lat),
        np.where(mask, a.est_lon, b.est_lon),
        np.where(mask, a.north_m, b.north_m),
        np.where(mask, a.east_m, b.east_m),
        np.where(mask, a.sigma_m, b.sigma_m),
        np.where(mask[:, None, None], a.cov, b.cov),
        np.where(mask, a.status, b.status).astype(np.int8),
        np.where(mask, a.reason, b.reason).astype(object),
    )


def _pick(ins: Intrinsics, idx: IntArray, n: int) -> Intrinsics:
    if ins.distortion:
        return ins

    def pick(a: FloatArray) -> FloatArray:
        out: FloatArray = np.broadcast_to(np.atleast_1d(a), (n,))[idx]
        return out

    return Intrinsics(
        pick(ins.fx), pick(ins.fy), pick(ins.ppx), pick(ins.ppy), pick(ins.width), pick(ins.height)
    )
