"""The DEM of a scene's ground plane, for sard's `[geo] dem` in the demo and the e2e tests.

The scene's ground is a plane through the origin (``[scene] slope_north_pct``,
``slope_east_pct``); its heights above mean sea level are the origin's AMSL altitude plus the
plane. Written as a small EPSG:4326 GeoTIFF (2 m pixels) through rasterio, the way a user's DEM
would come.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pymap3d

from sitl.scene.spec import SceneSpec

DEM_PIXEL_M = 2.0


def has_terrain(spec: SceneSpec) -> bool:
    """Whether the scene's ground is not level (then sard needs a DEM of it)."""
    return spec.settings.slope != (0.0, 0.0)


def write_scene_dem(spec: SceneSpec, path: Path, half_extent_m: float = 600.0) -> Path:
    """A GeoTIFF of the scene's ground, ``half_extent_m`` around the origin."""
    import rasterio
    from affine import Affine

    o = spec.scenario.origin
    sn, se = spec.settings.slope
    pixels = int(2 * half_extent_m / DEM_PIXEL_M)
    top, left, _ = pymap3d.ned2geodetic(half_extent_m, -half_extent_m, 0, o.lat_deg, o.lon_deg, 0)
    bottom, right, _ = pymap3d.ned2geodetic(
        -half_extent_m, half_extent_m, 0, o.lat_deg, o.lon_deg, 0
    )
    dlat, dlon = (top - bottom) / pixels, (right - left) / pixels
    lat = top - (np.arange(pixels) + 0.5) * dlat
    lon = left + (np.arange(pixels) + 0.5) * dlon
    north, east, _ = pymap3d.geodetic2ned(
        lat[:, None], lon[None, :], 0.0, o.lat_deg, o.lon_deg, 0.0
    )
    heights = (o.alt_amsl_m + sn * north + se * east).astype(np.float32)
    with rasterio.open(
        path, "w", driver="GTiff", width=pixels, height=pixels, count=1, dtype="float32",
        crs="EPSG:4326", transform=Affine(dlon, 0, left, 0, -dlat, top),
    ) as ds:  # fmt: skip
        ds.write(heights, 1)
    return path
