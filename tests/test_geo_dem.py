"""DEM input: `.hgt` tiles by memmap, GeoTIFFs (any CRS, nodata) by windows, `[geo] dem`."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from dem_support import hgt_name, write_geotiff, write_hgt

from sard.config.geo import GeoConfig
from sard.errors import ConfigError, InputError
from sard.geo.dem import Dem, GeoTiffDem, HgtTile, open_dem


def plane(lat: Any, lon: Any) -> Any:
    """A plane in degrees: exact under bilinear interpolation (heights in whole metres)."""
    return 1000.0 + 12000.0 * (lat - 46.0) - 6000.0 * (lon - 7.0)


def test_hgt_tile_is_bilinear_between_posts_and_void_is_nan(tmp_path: Path) -> None:
    path = write_hgt(tmp_path, 46, 7, plane)
    raw = np.fromfile(path, dtype=">i2").reshape(1201, 1201)
    raw[600, 600] = -32768  # a void post at the centre (46.5, 7.5)
    raw.tofile(path)
    tile = HgtTile.open(path)
    assert (tile.south, tile.west, tile.size) == (46, 7, 1201)
    rng = np.random.default_rng(1)
    lat, lon = 46 + rng.random(200) * 0.4, 7 + rng.random(200)
    np.testing.assert_allclose(tile.elevation_m(lat, lon), plane(lat, lon), atol=1e-6)
    assert np.isnan(tile.elevation_m(46.5, 7.5 + 0.5 / 1200)[0])  # next to the void
    assert np.isnan(tile.elevation_m(47.01, 7.5)[0])  # outside
    assert tile.resolution_m == pytest.approx(92.8, abs=0.1)


def test_hgt_name_south_west_and_bad_files(tmp_path: Path) -> None:
    assert hgt_name(-13, -72) == "S13W072.hgt"
    path = write_hgt(tmp_path, -13, -72, lambda la, lo: np.full(la.shape, 3400.0))
    tile = HgtTile.open(path)
    assert (tile.south, tile.west) == (-13, -72)
    assert tile.elevation_m(-12.5, -71.5)[0] == 3400.0
    bad = tmp_path / "N00E000.hgt"
    bad.write_bytes(b"\0" * 100)
    with pytest.raises(InputError, match="neither a 1″ nor a 3″"):
        HgtTile.open(bad)
    odd = tmp_path / "tile.hgt"
    odd.write_bytes(b"")
    with pytest.raises(InputError, match="N46E007"):
        HgtTile.open(odd)


def test_geotiff_geographic_with_nodata(tmp_path: Path) -> None:
    def with_hole(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
        z = plane(lat, lon)
        return np.where((lat > 46.05) & (lon < 7.01), -9999.0, z)

    path = write_geotiff(
        tmp_path / "dem.tif", with_hole, south=46.0, west=7.0, size_deg=0.1, pixels=600,
        nodata=-9999.0,
    )  # fmt: skip
    dem = GeoTiffDem(path)
    rng = np.random.default_rng(2)
    lat, lon = 46.001 + rng.random(100) * 0.04, 7.001 + rng.random(100) * 0.09
    np.testing.assert_allclose(dem.elevation_m(lat, lon), plane(lat, lon), atol=1e-2)
    assert np.isnan(dem.elevation_m(46.08, 7.005)[0])  # nodata
    assert np.isnan(dem.elevation_m(45.9, 7.05)[0])  # outside
    assert dem.resolution_m == pytest.approx(18.6, abs=0.1)
    dem.close()


def test_geotiff_in_utm_is_sampled_through_its_crs(tmp_path: Path) -> None:
    """UTM 32N: (0°, 9°E) is (500 000, 0); 0.001° north is 110.57 m × k0 0.9996 up."""
    import rasterio
    from affine import Affine

    res, n = 5.0, 200
    x = 499_500 + (np.arange(n) + 0.5) * res
    y = 500 - (np.arange(n) + 0.5) * res
    z = 100 + 0.1 * (y[:, None] - 0) + 0.05 * (x[None, :] - 500_000)
    path = tmp_path / "utm.tif"
    with rasterio.open(
        path, "w", driver="GTiff", width=n, height=n, count=1, dtype="float64",
        crs="EPSG:32632", transform=Affine(res, 0, 499_500, 0, -res, 500),
    ) as ds:  # fmt: skip
        ds.write(z, 1)
    dem = GeoTiffDem(path)
    south, west, north, east = dem.bounds  # the UTM square in degrees, a little wider
    assert south < -0.0045 and north > 0.0045 and west < 8.9956 and east > 9.0044
    assert dem.elevation_m(0.0, 9.0)[0] == pytest.approx(100.0, abs=1e-6)
    assert dem.elevation_m(0.001, 9.0)[0] == pytest.approx(100 + 0.1 * 110.574 * 0.9996, abs=0.01)
    assert dem.resolution_m == 5.0
    dem.close()


def test_geotiff_is_read_by_windows_not_whole(tmp_path: Path) -> None:
    path = write_geotiff(
        tmp_path / "big.tif", plane, south=46.0, west=7.0, size_deg=0.5, pixels=2048
    )
    dem = GeoTiffDem(path)
    lat = np.linspace(46.2, 46.21, 300)  # ~1.1 km of ray
    np.testing.assert_allclose(dem.elevation_m(lat, np.full(300, 7.3)), plane(lat, 7.3), atol=0.05)
    assert dem.windows_read <= 2  # of 64 windows
    dem.elevation_m(lat, np.full(300, 7.3))
    assert dem.windows_read <= 2  # cached
    dem.close()


def _rss_mb() -> float:
    with open(f"/proc/{os.getpid()}/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_a_1_arcsecond_tile_does_not_raise_rss_by_50_mb(tmp_path: Path) -> None:
    """A real-size 3601² tile (a sparse file: 25 MB of zeros on disk costs nothing); a fix's
    worth of heights reads a few pages of it."""
    path = tmp_path / "N46E007.hgt"
    with path.open("wb") as fh:
        fh.truncate(3601 * 3601 * 2)
    before = _rss_mb()
    dem = Dem.open([tmp_path])
    lat = np.linspace(46.2, 46.22, 400)
    for lon in np.linspace(7.1, 7.9, 50):  # 50 rays across the tile
        assert (dem.elevation_m(lat, np.full(400, lon)) == 0).all()
    assert dem.resolution_m == pytest.approx(30.9, abs=0.1)
    assert _rss_mb() - before < 50


def test_dem_takes_the_first_source_that_covers(tmp_path: Path) -> None:
    write_hgt(tmp_path, 46, 7, lambda la, lo: np.full(la.shape, 500.0))
    tif = write_geotiff(
        tmp_path / "fine.tif", lambda la, lo: np.full(la.shape, 510.0),
        south=46.1, west=7.1, size_deg=0.01, pixels=50,
    )  # fmt: skip
    dem = Dem.open([tif, tmp_path / "N46E007.hgt"])
    z = dem.elevation_m([46.105, 46.5, 48.0], [7.105, 7.5, 7.5])
    assert z[0] == pytest.approx(510.0)
    assert z[1] == 500.0
    assert np.isnan(z[2])
    fine = dem.sources[0]
    assert isinstance(fine, GeoTiffDem)
    assert fine.bounds == pytest.approx((46.1, 7.1, 46.11, 7.11))
    read = fine.windows_read
    dem.elevation_m(np.linspace(46.3, 46.4, 100), np.full(100, 7.3))  # away from the GeoTIFF
    assert fine.windows_read == read  # not even opened a window


def test_geo_dem_config_is_opened_or_refused_in_one_line(tmp_path: Path) -> None:
    assert open_dem(GeoConfig()) is None
    with pytest.raises(ConfigError, match=r"geo\.dem: .*no such DEM file"):
        open_dem(GeoConfig(dem=[str(tmp_path / "none.tif")]))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match=r"no \.hgt or \.tif files"):
        open_dem(GeoConfig(dem=[str(tmp_path / "empty")]))
    write_hgt(tmp_path, 46, 7, plane)
    with pytest.raises(ConfigError, match="no geoid model is installed"):
        open_dem(GeoConfig(dem=[str(tmp_path)], dem_vertical_datum="ellipsoid"))
    dem = open_dem(GeoConfig(dem=[str(tmp_path)]))
    assert dem is not None
    assert len(dem.sources) == 1
