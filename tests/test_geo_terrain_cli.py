"""`sard geolocate --dem`: the CSV contract over a sloping DEM (a GeoTIFF and an .hgt tile)."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from dem_support import write_geotiff, write_hgt

from sard.cli.main import main
from sard.geo import Intrinsics, orientation_from_angles, project

W, H, HFOV, VFOV = 1280, 720, 70.0, 42.0
INS = Intrinsics.from_fov(W, H, HFOV, VFOV)
HEADER = ["id", "lat", "lon", "alt_m", "alt_amsl_m", "yaw_deg", "gimbal_pitch_deg", "u", "v",
          "width", "height", "hfov_deg", "vfov_deg"]  # fmt: skip


def slope(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """~16 % up to the east, ~5 % up to the north; whole metres on every 3″ post."""
    return 1500.0 + 10.0 * 1200 * (lon - 7.0) + 5.0 * 1200 * (lat - 46.0)


def _poses(n: int, seed: int) -> tuple[list[list[str]], np.ndarray]:
    """Cameras 40–120 m above the slope looking at a ground point 30–250 m away."""
    rng = np.random.default_rng(seed)
    rows, truth = [], []
    for i in range(n):
        lat_c, lon_c = 46.3 + rng.random() * 0.1, 7.3 + rng.random() * 0.1
        alt_c = float(slope(np.array(lat_c), np.array(lon_c))) + rng.uniform(40, 120)
        bearing, dist = rng.uniform(0, 2 * math.pi), rng.uniform(30, 250)
        lat_t, lon_t, _ = pymap3d.ned2geodetic(
            dist * math.cos(bearing), dist * math.sin(bearing), 0, lat_c, lon_c, 0
        )
        h_t = float(slope(np.array(lat_t), np.array(lon_t)))
        n_t, e_t, d_t = pymap3d.geodetic2ned(lat_t, lon_t, h_t, lat_c, lon_c, alt_c)
        yaw = math.degrees(math.atan2(e_t, n_t)) + rng.uniform(-20, 20)
        depression = math.degrees(math.atan2(d_t, math.hypot(n_t, e_t)))
        pitch = -min(90.0, depression + rng.uniform(-12, 12))
        u, v, _ = project(n_t, e_t, d_t, orientation_from_angles(yaw, gimbal_pitch_deg=pitch), INS)
        rows.append([str(x) for x in (i, lat_c, lon_c, 7, alt_c, yaw, pitch, u[0], v[0], W, H,
                                      HFOV, VFOV)])  # fmt: skip
        truth.append((lat_t, lon_t, h_t))
    return rows, np.array(truth)


def _run(tmp_path: Path, rows: list[list[str]], *args: str) -> list[dict[str, str]]:
    src = tmp_path / "in.csv"
    with src.open("w", newline="", encoding="utf-8") as fh:
        csv.writer(fh).writerows([HEADER, *rows])
    out = tmp_path / "out.csv"
    assert main(["geolocate", "--input", str(src), "--output", str(out), *args]) == 0
    return list(csv.DictReader(io.StringIO(out.read_text())))


def _errors(out: list[dict[str, str]], truth: np.ndarray) -> np.ndarray:
    errs = []
    for row, (lat_t, lon_t, _) in zip(out, truth, strict=True):
        n, e, _ = pymap3d.geodetic2ned(float(row["est_lat"]), float(row["est_lon"]), 0,
                                       lat_t, lon_t, 0)  # fmt: skip
        errs.append(math.hypot(n, e))
    return np.array(errs)


@pytest.mark.parametrize("kind", ["geotiff", "hgt"])
def test_geolocate_dem_meets_the_contract_within_half_a_metre(tmp_path: Path, kind: str) -> None:
    if kind == "hgt":
        dem = write_hgt(tmp_path, 46, 7, slope)
    else:
        dem = write_geotiff(
            tmp_path / "slope.tif", slope, south=46.25, west=7.25, size_deg=0.25, pixels=900
        )
    rows, truth = _poses(40, seed=7)
    out = _run(tmp_path, rows, "--dem", str(dem))
    assert list(out[0]) == [*HEADER, "est_lat", "est_lon", "sigma_m", "status", "ground_alt_m",
                            "terrain"]  # fmt: skip
    assert {r["status"] for r in out} == {"ok"}
    assert {r["terrain"] for r in out} == {"dem"}
    errors = _errors(out, truth)
    assert errors.max() < 0.5, errors  # the contract
    # Exact geometry gives millimetres; a local frame at sea level instead of the camera's
    # 7.8 km gave 0.2–0.5 m here.
    assert errors.max() < 0.02, errors
    ground = np.array([float(r["ground_alt_m"]) for r in out])
    np.testing.assert_allclose(ground, truth[:, 2], atol=0.1)
    # alt_m (7 m in every row) was ignored: flat at 7 m would miss by tens of metres.
    flat = _run(tmp_path, rows)
    assert np.median(_errors(flat, truth)) > 10


def test_geolocate_dem_falls_back_to_flat_and_needs_alt_amsl(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dem = write_hgt(tmp_path, 46, 7, slope)
    rows, _ = _poses(2, seed=3)
    rows[1][1] = "48.5"  # no DEM here: flat from alt_m (7 m above the home ground)
    out = _run(tmp_path, rows, "--dem", str(dem))
    assert [r["terrain"] for r in out] == ["dem", "flat-home"]
    assert out[1]["ground_alt_m"] == ""
    cfg = tmp_path / "sard.toml"
    ground = round(float(rows[1][4]) - 50)  # 50 m below the camera
    cfg.write_text(f"[geo]\ndatum = 'amsl'\nground_elevation_m = {ground}\n")
    out = _run(tmp_path, rows, "--dem", str(dem), "--config", str(cfg))
    assert out[1]["terrain"] == "flat-configured"
    assert float(out[1]["ground_alt_m"]) == ground

    src = tmp_path / "no_amsl.csv"
    src.write_text("lat,lon,alt_m,yaw_deg,u,v,width,height,hfov_deg,vfov_deg\n"
                   "46.3,7.3,50,0,640,360,1280,720,70,42\n")  # fmt: skip
    assert main(["geolocate", "--input", str(src), "--dem", str(dem)]) == 2
    assert "missing required column(s): alt_amsl_m" in capsys.readouterr().err
    assert main(["geolocate", "--input", str(src), "--dem", str(tmp_path / "none.tif")]) == 2
    assert "no such DEM file" in capsys.readouterr().err
    assert main(["geolocate", "--input", str(src), "--dem", str(dem), "--method", "paper"]) == 2
    assert "--dem needs --method camera" in capsys.readouterr().err
