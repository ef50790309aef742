"""DEM files written by tests: GeoTIFFs through rasterio and SRTM ``.hgt`` tiles, from a height
function of (lat, lon); and a local-plane terrain for the ray-march's analytic checks."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt

from sard.geo.raymarch import _radii

FloatArray = npt.NDArray[np.float64]
HeightFn = Callable[[FloatArray, FloatArray], FloatArray]
"""Terrain height (m) of WGS84 (lat, lon) arrays."""


def write_geotiff(
    path: Path,
    height: HeightFn,
    *,
    south: float,
    west: float,
    size_deg: float,
    pixels: int,
    nodata: float | None = None,
    dtype: str = "float32",
) -> Path:
    """A square EPSG:4326 GeoTIFF; pixel centres carry ``height``."""
    import rasterio
    from affine import Affine

    res = size_deg / pixels
    centres = (np.arange(pixels) + 0.5) * res
    lat = (south + size_deg - centres)[:, None] * np.ones((1, pixels))
    lon = (west + centres)[None, :] * np.ones((pixels, 1))
    data = height(lat, lon).astype(dtype)
    with rasterio.open(
        path, "w", driver="GTiff", width=pixels, height=pixels, count=1, dtype=dtype,
        crs="EPSG:4326", transform=Affine(res, 0, west, 0, -res, south + size_deg), nodata=nodata,
        tiled=True, blockxsize=256, blockysize=256,
    ) as ds:  # fmt: skip
        ds.write(data, 1)
    return path


def hgt_name(south: int, west: int) -> str:
    ns, ew = "N" if south >= 0 else "S", "E" if west >= 0 else "W"
    return f"{ns}{abs(south):02d}{ew}{abs(west):03d}.hgt"


def write_hgt(directory: Path, south: int, west: int, height: HeightFn, size: int = 1201) -> Path:
    """An ``.hgt`` tile (big-endian int16, north row first) of rounded ``height``."""
    step = 1.0 / (size - 1)
    lat = (south + 1 - np.arange(size) * step)[:, None] * np.ones((1, size))
    lon = (west + np.arange(size) * step)[None, :] * np.ones((size, 1))
    z = np.round(height(lat, lon)).astype(">i2")
    path = directory / hgt_name(south, west)
    z.tofile(path)
    return path


class LocalTerrain:
    """Heights given in the metres north/east of an origin, with the ray-march's own local
    frame (WGS84 radii of curvature at the origin, at height ``alt0``: the camera's), so a
    plane here is a plane there."""

    def __init__(
        self,
        lat0: float,
        lon0: float,
        fn: Callable[[FloatArray, FloatArray], FloatArray],
        alt0: float = 0.0,
    ) -> None:
        self.lat0, self.lon0, self.fn = lat0, lon0, fn
        m, n = _radii(np.array([lat0]))
        self.m, self.n = float(m[0]) + alt0, float(n[0]) + alt0
        self.coslat = float(np.cos(np.radians(lat0)))

    def local(self, lat: FloatArray, lon: FloatArray) -> tuple[FloatArray, FloatArray]:
        north = np.radians(np.asarray(lat) - self.lat0) * self.m
        east = np.radians(np.asarray(lon) - self.lon0) * self.n * self.coslat
        return north, east

    def latlon(self, north: float, east: float) -> tuple[float, float]:
        return (
            self.lat0 + float(np.degrees(north / self.m)),
            self.lon0 + float(np.degrees(east / (self.n * self.coslat))),
        )

    def elevation_m(self, lat_deg: object, lon_deg: object) -> FloatArray:
        lat = np.atleast_1d(np.asarray(lat_deg, dtype=np.float64))
        lon = np.atleast_1d(np.asarray(lon_deg, dtype=np.float64))
        north, east = self.local(lat, lon)
        out: FloatArray = np.asarray(self.fn(north, east), dtype=np.float64) * np.ones_like(north)
        return out
