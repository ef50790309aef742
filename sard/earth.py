"""The sphere sard measures local distances on: one radius and one distance for every module.

Fixes, tracks, gates, fleets and map files are within a few kilometres of each other, where a
sphere of the mean radius is within 0.5 % of WGS84; a dependency-free module so that telemetry,
alerts and tools import it without the geolocation stack.
"""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6_371_008.8
"""WGS84's mean radius (IUGG R1)."""

LatLon = tuple[float, float]
"""WGS84 degrees."""


def distance_m(a: LatLon, b: LatLon) -> float:
    """Great-circle distance (haversine; symmetric in its two points, exactly; across the
    antimeridian too)."""
    p1, p2 = math.radians(a[0]), math.radians(b[0])
    dp, dl = p2 - p1, math.radians(b[1] - a[1])
    h = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(h)))
