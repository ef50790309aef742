"""Digital elevation models: GeoTIFF (rasterio, any CRS) and SRTM/Copernicus ``.hgt`` tiles.

A fix needs a few hundred heights along one ray, not a 1°×1° tile: ``.hgt`` tiles are
memory-mapped (only the pages a query touches are read), GeoTIFFs are read in small windows
(`BLOCK_PX` square) kept in a small LRU cache. Heights are bilinear between the four grid
posts around a point; a post that is void (``.hgt`` −32768) or nodata (the GeoTIFF's value)
makes the point NaN, and so does a point outside every source: the caller falls back to the
flat datum there (`sard.geo.terrain`).

Vertical datum: ``.hgt`` heights (SRTM, Copernicus GLO-30) are geoid heights (EGM96 /
EGM2008, which differ by < 1 m in most places); a GeoTIFF's is whatever ``[geo]
dem_vertical_datum`` declares. No geoid grid is converted here (see docs/geolocation.md).
"""

from __future__ import annotations

import math
import re
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
import numpy.typing as npt

from sard.errors import ConfigError, InputError
from sard.geo.frames import ArrayLike, FloatArray

HGT_VOID = -32768
HGT_SIZES = {3601 * 3601 * 2: 3601, 1201 * 1201 * 2: 1201}
"""File size → posts per side: 1″ (SRTM1, Copernicus) and 3″ (SRTM3) tiles."""
HGT_NAME = re.compile(r"^([NS])(\d{2})([EW])(\d{3})", re.IGNORECASE)
BLOCK_PX = 256
"""Side of one GeoTIFF window read (pixels)."""
CACHE_BLOCKS = 16
"""Windows kept per GeoTIFF (16 × 256² float32 = 4 MiB)."""
MAX_FILES = 1024
"""At most this many DEM files in one `Dem` (a directory of tiles included: a 1″ tile is
memory-mapped, not read, so a region's tiles cost address space and file handles only)."""
METRES_PER_DEG = 111_320.0

if TYPE_CHECKING:
    from sard.config.geo import GeoConfig

IntArray = npt.NDArray[np.intp]


class DemSource(Protocol):
    """One raster: its name, its post spacing (m) and heights at WGS84 positions (NaN = none)."""

    @property
    def name(self) -> str: ...

    @property
    def resolution_m(self) -> float: ...

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(south, west, north, east) in WGS84 degrees, at least what it covers."""
        ...

    def elevation_m(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> FloatArray: ...


def _bilinear(
    row: FloatArray, col: FloatArray, posts: tuple[int, int], fetch: _Fetch
) -> FloatArray:
    """Bilinear height at fractional post indices; NaN outside the grid or next to a void."""
    n_rows, n_cols = posts
    out = np.full(row.shape, np.nan)
    with np.errstate(invalid="ignore"):
        inside = (row >= 0) & (row <= n_rows - 1) & (col >= 0) & (col <= n_cols - 1)
    if not inside.any():
        return out
    r, c = row[inside], col[inside]
    r0 = np.minimum(np.floor(r).astype(np.intp), n_rows - 2)
    c0 = np.minimum(np.floor(c).astype(np.intp), n_cols - 2)
    fr, fc = r - r0, c - c0
    z00, z01 = fetch(r0, c0), fetch(r0, c0 + 1)
    z10, z11 = fetch(r0 + 1, c0), fetch(r0 + 1, c0 + 1)
    top = z00 * (1 - fc) + z01 * fc
    bottom = z10 * (1 - fc) + z11 * fc
    out[inside] = top * (1 - fr) + bottom * fr
    return out


class _Fetch(Protocol):
    def __call__(self, rows: IntArray, cols: IntArray) -> FloatArray: ...


def _latlon(lat_deg: ArrayLike, lon_deg: ArrayLike) -> tuple[FloatArray, FloatArray]:
    lat, lon = np.broadcast_arrays(
        np.atleast_1d(np.asarray(lat_deg, dtype=np.float64)),
        np.atleast_1d(np.asarray(lon_deg, dtype=np.float64)),
    )
    return lat, lon


@dataclass(slots=True)
class HgtTile:
    """An SRTM/Copernicus ``.hgt`` tile: big-endian int16 posts, north row first, named by its
    south-west corner (``N46E007.hgt``); posts sit on the whole-degree lines (the edges are
    shared with the neighbours)."""

    path: Path
    south: int
    west: int
    size: int
    _posts: npt.NDArray[np.int16] = field(repr=False)

    @classmethod
    def open(cls, path: Path) -> HgtTile:
        m = HGT_NAME.match(path.name)
        if m is None:
            raise InputError(f"{path}: not an .hgt tile name like N46E007.hgt")
        south = int(m[2]) * (1 if m[1].upper() == "N" else -1)
        west = int(m[4]) * (1 if m[3].upper() == "E" else -1)
        try:
            nbytes = path.stat().st_size
            size = HGT_SIZES.get(nbytes)
            if size is None:
                raise InputError(f"{path}: {nbytes} bytes is neither a 1″ nor a 3″ .hgt tile")
            posts = np.memmap(path, dtype=">i2", mode="r", shape=(size, size))
        except OSError as err:
            raise InputError(f"{path}: cannot read: {err.strerror or err}") from err
        return cls(path, south, west, size, posts)

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def resolution_m(self) -> float:
        return METRES_PER_DEG / (self.size - 1)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return (self.south, self.west, self.south + 1.0, self.west + 1.0)

    def _fetch(self, rows: IntArray, cols: IntArray) -> FloatArray:
        z = self._posts[rows, cols].astype(np.float64)
        z[z == HGT_VOID] = np.nan
        return z

    def elevation_m(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> FloatArray:
        lat, lon = _latlon(lat_deg, lon_deg)
        step = self.size - 1
        row = (self.south + 1 - lat) * step
        col = (lon - self.west) * step
        return _bilinear(row, col, (self.size, self.size), self._fetch)


class GeoTiffDem:
    """A single-band GeoTIFF in any CRS, read by windows through rasterio.

    Query positions are WGS84 lat/lon, transformed into the raster's CRS; pixel values are
    taken at pixel centres (GDAL's area convention). rasterio datasets are not thread-safe:
    reads hold a lock.
    """

    def __init__(self, path: Path) -> None:
        import rasterio  # the daemon imports it only when [geo] dem is set
        from rasterio.errors import RasterioError

        self.path = path
        try:
            self._ds = rasterio.open(path)
        except (RasterioError, OSError) as err:
            raise InputError(f"{path}: not a readable GeoTIFF: {err}") from err
        ds = self._ds
        if ds.crs is None:
            ds.close()
            raise InputError(f"{path}: the GeoTIFF has no CRS")
        self._geographic = bool(ds.crs.is_geographic) and ds.crs.to_epsg() == 4326
        self._inverse = ~ds.transform
        self._nodata = ds.nodata
        self._lock = threading.Lock()
        self._blocks: OrderedDict[tuple[int, int], npt.NDArray[np.float32]] = OrderedDict()
        self.windows_read = 0
        """How many windows were read from the file (tests: never the whole tile)."""
        pixel = math.hypot(ds.transform.a, ds.transform.b)
        self._res = pixel * METRES_PER_DEG if ds.crs.is_geographic else pixel * _unit(ds.crs)
        from rasterio.warp import transform_bounds

        west, south, east, north = transform_bounds(ds.crs, "EPSG:4326", *ds.bounds, densify_pts=21)
        self._bounds = (float(south), float(west), float(north), float(east))

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def resolution_m(self) -> float:
        return float(self._res)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return self._bounds

    def close(self) -> None:
        self._ds.close()

    def _block(self, br: int, bc: int) -> npt.NDArray[np.float32]:
        key = (br, bc)
        cached = self._blocks.get(key)
        if cached is not None:
            self._blocks.move_to_end(key)
            return cached
        from rasterio.windows import Window

        ds = self._ds
        r0, c0 = br * BLOCK_PX, bc * BLOCK_PX
        window = Window(c0, r0, min(BLOCK_PX, ds.width - c0), min(BLOCK_PX, ds.height - r0))
        block: npt.NDArray[np.float32] = ds.read(1, window=window, out_dtype=np.float32)
        self.windows_read += 1
        if self._nodata is not None and not math.isnan(self._nodata):
            block[block == np.float32(self._nodata)] = np.nan
        self._blocks[key] = block
        if len(self._blocks) > CACHE_BLOCKS:
            self._blocks.popitem(last=False)
        return block

    def _fetch(self, rows: IntArray, cols: IntArray) -> FloatArray:
        out = np.empty(rows.shape, dtype=np.float64)
        br, bc = rows // BLOCK_PX, cols // BLOCK_PX
        keys = br * (self._ds.width // BLOCK_PX + 1) + bc
        for key in np.unique(keys):
            sel = keys == key
            b_r, b_c = int(br[sel][0]), int(bc[sel][0])
            block = self._block(b_r, b_c)
            out[sel] = block[rows[sel] - b_r * BLOCK_PX, cols[sel] - b_c * BLOCK_PX]
        return out

    def elevation_m(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> FloatArray:
        lat, lon = _latlon(lat_deg, lon_deg)
        shape = lat.shape
        lat, lon = lat.ravel(), lon.ravel()
        if self._geographic:
            x, y = lon, lat
        else:
            from rasterio.warp import transform

            finite = np.isfinite(lat) & np.isfinite(lon)
            x, y = np.full(lat.shape, np.nan), np.full(lat.shape, np.nan)
            if finite.any():
                xs, ys = transform("EPSG:4326", self._ds.crs, lon[finite], lat[finite])
                x[finite], y[finite] = xs, ys
        inv = self._inverse
        col = inv.a * x + inv.b * y + inv.c
        row = inv.d * x + inv.e * y + inv.f
        posts = (self._ds.height, self._ds.width)
        with self._lock:
            z = _bilinear(np.asarray(row) - 0.5, np.asarray(col) - 0.5, posts, self._fetch)
        return z.reshape(shape)


def _unit(crs: object) -> float:
    factor = getattr(crs, "linear_units_factor", None)
    try:
        return float(factor[1]) if factor else 1.0
    except (TypeError, ValueError, IndexError):
        return 1.0


@dataclass(slots=True)
class Dem:
    """Several DEM sources: the first that has a height at a point gives it (NaN: none does)."""

    sources: list[DemSource]

    @classmethod
    def open(cls, paths: Sequence[str | Path]) -> Dem:
        """GeoTIFF files, ``.hgt`` files and directories of ``.hgt`` tiles (and GeoTIFFs)."""
        files: list[Path] = []
        for entry in paths:
            p = Path(entry).expanduser()
            if p.is_dir():
                found = sorted(
                    f for f in p.iterdir() if f.suffix.lower() in (".hgt", ".tif", ".tiff")
                )
                if not found:
                    raise InputError(f"{p}: no .hgt or .tif files in the directory")
                files.extend(found)
            elif p.exists():
                files.append(p)
            else:
                raise InputError(f"{p}: no such DEM file or directory")
        if len(files) > MAX_FILES:
            raise InputError(f"more than {MAX_FILES} DEM files ({len(files)})")
        sources: list[DemSource] = [
            HgtTile.open(f) if f.suffix.lower() == ".hgt" else GeoTiffDem(f) for f in files
        ]
        return cls(sources)

    def close(self) -> None:
        """Close the GeoTIFFs (a memory-mapped tile goes with its last reference)."""
        for source in self.sources:
            if isinstance(source, GeoTiffDem):
                source.close()

    @property
    def resolution_m(self) -> float:
        """The finest post spacing of the sources (m)."""
        return min((s.resolution_m for s in self.sources), default=30.0)

    def elevation_m(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> FloatArray:
        lat, lon = _latlon(lat_deg, lon_deg)
        out = np.full(lat.shape, np.nan)
        for source in self.sources:
            south, west, north, east = source.bounds
            with np.errstate(invalid="ignore"):
                todo = np.isnan(out) & (lat >= south) & (lat <= north)
                todo &= (lon >= west) & (lon <= east)
            if todo.any():  # a directory of tiles: only the ones under the ray are read
                out[todo] = source.elevation_m(lat[todo], lon[todo])
        return out


def open_dem(geo: GeoConfig) -> Dem | None:
    """The ``[geo] dem`` files for the daemon (None when empty), or a `ConfigError`: a
    missing or unreadable file, or an ellipsoidal DEM, which the autopilot's AMSL (geoid)
    altitude cannot be compared with without a geoid model (none is installed)."""
    if not geo.dem:
        return None
    if geo.dem_vertical_datum == "ellipsoid":
        raise ConfigError(
            "geo.dem_vertical_datum",
            [
                "'ellipsoid' DEM heights cannot be compared with the autopilot's AMSL (geoid) "
                "altitude: no geoid model is installed; use a geoid-referenced DEM (SRTM, "
                "Copernicus) or convert it"
            ],
        )
    try:
        return Dem.open(geo.dem)
    except InputError as err:
        raise ConfigError("geo.dem", [str(err)]) from err
