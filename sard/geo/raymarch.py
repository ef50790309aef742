"""March pixel rays over a DEM: where each ray first meets the terrain.

Each ray leaves the camera (WGS84 lat/lon, height in the DEM's vertical datum) along its NED
direction and is sampled every ``step_m`` (3-D distance, at most half a DEM post spacing, so a
ridge one post wide is not stepped over). The first sample at or below the terrain (bilinear
height, plus the target's own height above it) brackets the crossing, refined by bisection:
the first crossing wins, so a ridge in front hides the valley behind it. The ray's height
includes the earth's curvature (``s²/2R`` at horizontal distance s), which is 0.3 m at 2 km.

Vectorised over rays, in chunks of `CHUNK` samples per ray; a ray is done when it crosses,
leaves the DEM (`UNCOVERED`: the caller falls back to the flat datum), passes ``max_range_m``
horizontally or sinks below `LOWEST_GROUND_M` (`MISS`: no intersection).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sard.geo.datum import TerrainProvider
from sard.geo.frames import ArrayLike, FloatArray

HIT, MISS, UNCOVERED, BELOW = 0, 1, 2, 3
"""Outcome per ray: crossed the terrain; covered all the way but no crossing in range; left
the DEM's coverage first; camera at or below the terrain."""
CHUNK = 32
BISECTIONS = 20
"""A 15 m step refined to 15 µm."""
LOWEST_GROUND_M = -500.0
"""No terrain on earth is lower (the Dead Sea shore is −430 m)."""
WGS84_A = 6_378_137.0
WGS84_E2 = 6.694_379_990_14e-3
MIN_GRAZING = 1e-3
"""tan of the grazing angle below which the DEM term of sigma is capped (a tangent ray)."""


@dataclass(frozen=True, slots=True)
class RayHits:
    """Where N rays meet the DEM; NaN where ``outcome != HIT``."""

    outcome: npt.NDArray[np.int8]
    t_m: FloatArray
    """Slant distance from the camera to the crossing (m)."""
    north_m: FloatArray
    east_m: FloatArray
    drop_m: FloatArray
    """The crossing's down coordinate in the camera's NED frame: the height of the flat plane
    through it, for `ground_fix`."""
    ground_alt_m: FloatArray
    """Terrain height at the crossing (DEM datum, m)."""
    horizontal_per_vertical: FloatArray
    """How far the crossing moves horizontally per metre the terrain is higher:
    1 / (tan(depression) + slope along the ray) = 1 / tan(grazing angle)."""


def _radii(lat_deg: FloatArray) -> tuple[FloatArray, FloatArray]:
    s = np.sin(np.radians(lat_deg))
    w = 1 - WGS84_E2 * s * s
    meridian = WGS84_A * (1 - WGS84_E2) / w**1.5
    normal = WGS84_A / np.sqrt(w)
    return meridian, normal


class _Frame:
    """Local north/east offsets (m) around each camera → WGS84, for a few km: the radii of
    curvature at the camera's height (at 4 km up a degree is 0.06 % longer than at sea level:
    12 cm at 200 m)."""

    def __init__(self, lat: FloatArray, lon: FloatArray, alt: FloatArray) -> None:
        self.lat, self.lon = lat, lon
        m, n = _radii(lat)
        self.m, self.n = m + alt, n + alt
        self.coslat = np.cos(np.radians(lat))
        self.radius = np.sqrt(m * n) + alt

    def latlon(
        self, idx: npt.NDArray[np.intp], north: FloatArray, east: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        m, n, c = (a[idx].reshape(idx.shape + (1,) * (north.ndim - 1)) for a in
                   (self.m, self.n, self.coslat))  # fmt: skip
        lat0 = self.lat[idx].reshape(m.shape)
        lon0 = self.lon[idx].reshape(m.shape)
        return lat0 + np.degrees(north / m), lon0 + np.degrees(east / (n * c))


def march(
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    directions: FloatArray,
    terrain: TerrainProvider,
    *,
    target_height_m: ArrayLike = 0.0,
    max_range_m: float = 2000.0,
    step_m: float = 5.0,
) -> RayHits:
    """March N rays (NED ``directions`` (N, 3), any length) from cameras at ``alt_m`` (the
    DEM's datum) onto ``terrain`` raised by ``target_height_m``. See the module doc."""
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    n = len(d)
    lat, lon, alt, th = (
        np.broadcast_to(np.atleast_1d(np.asarray(a, dtype=np.float64)), (n,)).copy()
        for a in (lat_deg, lon_deg, alt_m, target_height_m)
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        hlen = np.hypot(d[:, 0], d[:, 1])
        t_range = np.where(hlen > 0, max_range_m / hlen, np.inf)
        t_sink = np.where(d[:, 2] > 0, (alt - LOWEST_GROUND_M) / d[:, 2], np.inf)
    t_max = np.minimum(t_range, t_sink)
    frame = _Frame(lat, lon, np.where(np.isfinite(alt), alt, 0.0))
    outcome = np.full(n, MISS, dtype=np.int8)
    lo = np.full(n, np.nan)
    hi = np.full(n, np.nan)

    def height_gap(idx: npt.NDArray[np.intp], t: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Ray height minus (terrain + target height) at distances t (idx-shaped rows)."""
        shape = (len(idx),) + (1,) * (t.ndim - 1)
        dn, de, dz = (d[idx, k].reshape(shape) for k in range(3))
        north, east = dn * t, de * t
        la, lo_ = frame.latlon(idx, north, east)
        ground = terrain.elevation_m(la.ravel(), lo_.ravel()).reshape(t.shape)
        s2 = north * north + east * east
        ray = alt[idx].reshape(shape) - dz * t + s2 / (2 * frame.radius[idx].reshape(shape))
        return ray - ground - th[idx].reshape(shape), ground

    active = np.flatnonzero(np.isfinite(t_max) & np.isfinite(d).all(axis=1))
    k0 = 0
    while active.size:
        t = (k0 + np.arange(CHUNK, dtype=np.float64))[None, :] * step_m
        t = np.broadcast_to(t, (active.size, CHUNK))
        gap, ground = height_gap(active, t)
        beyond = t > t_max[active, None]
        crossed = (gap <= 0) & ~beyond
        gone = np.isnan(ground) & ~beyond
        event = crossed | gone | beyond
        has = event.any(axis=1)
        first = np.argmax(event, axis=1)
        rows = np.arange(active.size)
        for_row = np.flatnonzero(has)
        k = first[for_row]
        idx = active[for_row]
        is_cross = crossed[for_row, k]
        is_gone = gone[for_row, k] & ~is_cross
        at_start = (k0 + k) == 0
        outcome[idx[is_cross & at_start]] = BELOW
        outcome[idx[is_gone]] = UNCOVERED
        outcome[idx[~is_cross & ~is_gone]] = MISS
        bracket = is_cross & ~at_start
        hit_idx = idx[bracket]
        outcome[hit_idx] = HIT
        t_hit = t[rows[for_row][bracket], k[bracket]]
        lo[hit_idx], hi[hit_idx] = t_hit - step_m, t_hit
        active = active[~has]
        k0 += CHUNK

    hit = np.flatnonzero(outcome == HIT)
    t_m = np.full(n, np.nan)
    north = np.full(n, np.nan)
    east = np.full(n, np.nan)
    drop = np.full(n, np.nan)
    ground_alt = np.full(n, np.nan)
    per_vertical = np.full(n, np.nan)
    if hit.size:
        a, b = lo[hit], hi[hit]
        for _ in range(BISECTIONS):
            mid = (a + b) / 2
            gap, _ground = height_gap(hit, mid)
            above = gap > 0
            a = np.where(above, mid, a)
            b = np.where(above, b, mid)
        t_hit = (a + b) / 2
        _gap, ground = height_gap(hit, t_hit)
        dh = d[hit]
        t_m[hit] = t_hit
        north[hit], east[hit] = dh[:, 0] * t_hit, dh[:, 1] * t_hit
        drop[hit] = dh[:, 2] * t_hit
        ground_alt[hit] = ground
        per_vertical[hit] = _per_vertical(frame, hit, north[hit], east[hit], dh, terrain, step_m)
    return RayHits(outcome, t_m, north, east, drop, ground_alt, per_vertical)


def _per_vertical(  # noqa: PLR0917
    frame: _Frame,
    idx: npt.NDArray[np.intp],
    north: FloatArray,
    east: FloatArray,
    d: FloatArray,
    terrain: TerrainProvider,
    step_m: float,
) -> FloatArray:
    """1 / tan(grazing) at the crossings: the terrain's slope along the ray by a central
    difference one step either side, plus the ray's depression."""
    hlen = np.hypot(d[:, 0], d[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        un, ue = np.where(hlen > 0, d[:, 0] / hlen, 0.0), np.where(hlen > 0, d[:, 1] / hlen, 0.0)
    ahead = frame.latlon(idx, north + un * step_m, east + ue * step_m)
    behind = frame.latlon(idx, north - un * step_m, east - ue * step_m)
    slope = (terrain.elevation_m(*ahead) - terrain.elevation_m(*behind)) / (2 * step_m)
    slope = np.where(np.isfinite(slope), slope, 0.0)
    rise = d[:, 2] + slope * hlen
    out: FloatArray = hlen / np.maximum(rise, MIN_GRAZING)
    return out
