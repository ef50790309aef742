"""The paper's 60 measurements (its Table IX; carried in tests/data/paper/, see its README)."""

from __future__ import annotations

import csv

import numpy as np
import pymap3d
import pytest
from data_support import PAPER_MEASUREMENTS

from sard.geo import Observations, fuse_fixes
from sard.geo.observations import rows_to_columns


@pytest.fixture(scope="module")
def table() -> tuple[Observations, dict[str, list[str]]]:
    with PAPER_MEASUREMENTS.open(encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    columns = rows_to_columns(rows[0], rows[1:])
    return Observations.from_columns(columns, len(rows) - 1), columns


def _col(columns: dict[str, list[str]], name: str) -> np.ndarray:
    return np.array([float(x) for x in columns[name]])


def _errors(lat: np.ndarray, lon: np.ndarray, columns: dict[str, list[str]]) -> np.ndarray:
    n, e, _ = pymap3d.geodetic2ned(
        lat, lon, 0.0, _col(columns, "gt_lat"), _col(columns, "gt_lon"), 0.0
    )
    return np.asarray(np.hypot(n, e))


def test_paper_method_reproduces_the_published_estimates(
    table: tuple[Observations, dict[str, list[str]]],
) -> None:
    obs, columns = table
    fixes = obs.fixes(method="paper")
    assert len(fixes) == 60 and fixes.ok.all()
    assert np.abs(fixes.est_lat - _col(columns, "paper_est_lat")).max() < 1e-6
    assert np.abs(fixes.est_lon - _col(columns, "paper_est_lon")).max() < 1e-6
    # Rounded like the CSV, they are the same numbers.
    assert (np.round(fixes.est_lat, 6) == _col(columns, "paper_est_lat")).all()
    assert (np.round(fixes.est_lon, 6) == _col(columns, "paper_est_lon")).all()
    assert _errors(fixes.est_lat, fixes.est_lon, columns).mean() == pytest.approx(1.02, abs=0.01)


def test_camera_with_the_nominal_gimbal_is_biased_in_the_oblique_flights(
    table: tuple[Observations, dict[str, list[str]]],
) -> None:
    obs, columns = table
    fixes = obs.fixes(method="camera")
    err = _errors(fixes.est_lat, fixes.est_lon, columns).reshape(4, 15).mean(axis=1)
    assert err[1] == pytest.approx(1.7, abs=0.05)  # 15 m, −45°
    assert err[3] == pytest.approx(5.3, abs=0.05)  # 30 m, −45°
    assert err[0] < 0.6 and err[2] < 1.2  # nadir flights


@pytest.mark.parametrize("method", ["paper", "camera"])
def test_fused_fix_is_as_good_as_the_plain_mean(
    table: tuple[Observations, dict[str, list[str]]], method: str
) -> None:
    obs, columns = table
    fixes = obs.fixes(method=method)  # type: ignore[arg-type]
    tracks = np.array(columns["track"])
    gt_lat, gt_lon = _col(columns, "gt_lat")[0], _col(columns, "gt_lon")[0]
    fused_err, mean_err = [], []
    for name in dict.fromkeys(columns["track"]):
        sel = tracks == name
        fused = fuse_fixes(fixes.est_lat[sel], fixes.est_lon[sel], fixes.cov[sel])
        assert fused.n_used + fused.n_rejected == 15
        n, e, _ = pymap3d.geodetic2ned(fused.lat, fused.lon, 0, gt_lat, gt_lon, 0)
        fused_err.append(float(np.hypot(n, e)))
        lat_m, lon_m = fixes.est_lat[sel].mean(), fixes.est_lon[sel].mean()
        n, e, _ = pymap3d.geodetic2ned(lat_m, lon_m, 0, gt_lat, gt_lon, 0)
        mean_err.append(float(np.hypot(n, e)))
        # The reported 1-σ is not absurdly small for what it claims.
        assert fused.sigma_m > 0.2
    # The plain means land 0.01–0.59 m off; the fused fixes within 2 cm of them or better.
    assert max(fused_err) < 0.61
    assert np.mean(fused_err) <= np.mean(mean_err) + 0.01
    assert all(f <= m + 0.02 for f, m in zip(fused_err, mean_err, strict=True))
