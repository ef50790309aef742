"""Height above the ground under the target: the datum, and the terrain it is measured from.

``relative`` (default): the autopilot's altitude above home, i.e. the ground is flat at the
home elevation. ``amsl``: altitude above mean sea level minus the terrain elevation, from a
`TerrainProvider` (a flat one now, a DEM later). The flat provider is evaluated under the
camera; a DEM would need the elevation under the target, found by walking the ray.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from sard.geo.frames import ArrayLike, FloatArray

Datum = Literal["relative", "amsl"]


class TerrainProvider(Protocol):
    """Ground elevation above mean sea level (m) at WGS84 positions."""

    def elevation_m(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> FloatArray: ...


@dataclass(frozen=True, slots=True)
class FlatTerrain:
    """The same ground elevation everywhere (`[geo] ground_elevation_m`)."""

    elevation: float = 0.0

    def elevation_m(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> FloatArray:
        shape = np.broadcast(np.atleast_1d(lat_deg), np.atleast_1d(lon_deg)).shape
        return np.full(shape, self.elevation, dtype=np.float64)


def height_above_ground(
    datum: Datum,
    *,
    relative_alt_m: ArrayLike | None = None,
    amsl_alt_m: ArrayLike | None = None,
    lat_deg: ArrayLike = 0.0,
    lon_deg: ArrayLike = 0.0,
    terrain: TerrainProvider | None = None,
) -> FloatArray:
    """The camera's height above the ground (m) for `ground_fix`'s ``alt_m``."""
    if datum == "relative":
        if relative_alt_m is None:
            raise ValueError("datum 'relative' needs relative_alt_m")
        return np.atleast_1d(np.asarray(relative_alt_m, dtype=np.float64))
    if datum == "amsl":
        if amsl_alt_m is None:
            raise ValueError("datum 'amsl' needs amsl_alt_m")
        ground = (terrain or FlatTerrain()).elevation_m(lat_deg, lon_deg)
        return np.atleast_1d(np.asarray(amsl_alt_m, dtype=np.float64)) - ground
    raise ValueError(f"datum must be 'relative' or 'amsl', got {datum!r}")
