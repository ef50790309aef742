"""`sard geolocate` and `sard calibrate`: the CSV contract, errors, and config writing."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from data_support import PAPER_MEASUREMENTS

from sard.cli.main import main
from sard.config import load_config
from sard.geo import Intrinsics, orientation_from_angles, project

TARGET = (50.294249, 18.673323)

HEADER = ["id", "lat", "lon", "alt_m", "yaw_deg", "gimbal_pitch_deg", "u", "v", "width",
          "height", "hfov_deg", "vfov_deg", "track", "note"]  # fmt: skip


def _row(**kw: object) -> list[str]:
    base: dict[str, object] = {
        "id": 1, "lat": 50.2942, "lon": 18.6733, "alt_m": 30, "yaw_deg": 0,
        "gimbal_pitch_deg": -90, "u": 960, "v": 540, "width": 1920, "height": 1080,
        "hfov_deg": 76, "vfov_deg": 49, "track": "a", "note": "keep, me",
    }  # fmt: skip
    base.update(kw)
    return [str(base[h]) for h in HEADER]


def _write(path: Path, header: list[str], rows: list[list[str]]) -> Path:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


def _read(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def test_geolocate_contract_bad_rows_and_pass_through(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows = [
        _row(id=1),
        _row(id=2, lat="nan"),
        _row(id=3, lat=95),
        _row(id=4, alt_m=0),
        _row(id=5, u=5000),
        _row(id=6, gimbal_pitch_deg=0, v=100),
        _row(id=7, alt_m="high"),
        _row(id=8, gimbal_pitch_deg=-45, yaw_deg=90, track="b"),
    ]
    src = _write(tmp_path / "in.csv", HEADER, rows)
    assert main(["geolocate", "--input", str(src)]) == 0
    out = _read(capsys.readouterr().out)
    assert list(out[0].keys()) == [*HEADER, "est_lat", "est_lon", "sigma_m", "status"]
    assert [r["status"] for r in out] == [
        "ok",
        "invalid: non-finite input",
        "invalid: |lat| > 90",
        "invalid: alt_m <= 0",
        "invalid: pixel outside the image",
        "no_intersection",
        "invalid: bad number in alt_m: 'high'",
        "ok",
    ]
    assert all(r["note"] == "keep, me" for r in out)
    assert out[0]["est_lat"] == "50.29420000" and out[0]["est_lon"] == "18.67330000"
    assert out[1]["est_lat"] == "" and out[1]["sigma_m"] == ""
    # −45° from 30 m, facing east: 30 m east of the drone.
    n, e, _ = pymap3d.geodetic2ned(
        float(out[7]["est_lat"]), float(out[7]["est_lon"]), 0, 50.2942, 18.6733, 0
    )
    assert (n, e) == pytest.approx((0.0, 30.0), abs=1e-3)
    assert float(out[7]["sigma_m"]) > float(out[0]["sigma_m"])


def test_geolocate_defaults_and_focal_columns(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    header = ["lat", "lon", "alt_m", "yaw_deg", "u", "v", "width", "height", "fx", "fy", "ppx"]
    fx = 960 / np.tan(np.radians(38))
    src = _write(tmp_path / "in.csv", header, [["0", "0", "10", "0", "960", "540", "1920",
                                                "1080", str(fx), str(fx), ""]])  # fmt: skip
    out_file = tmp_path / "out.csv"
    assert main(["geolocate", "--input", str(src), "--output", str(out_file)]) == 0
    assert capsys.readouterr().out == ""
    (row,) = _read(out_file.read_text())
    assert row["status"] == "ok"  # nadir by default, principal point at the centre
    assert float(row["est_lat"]) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize(
    ("drop", "named"),
    [("alt_m", "alt_m"), ("hfov_deg", "hfov_deg+vfov_deg or fx+fy"), ("u", "u")],
)
def test_missing_required_column_exits_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], drop: str, named: str
) -> None:
    keep = [i for i, h in enumerate(HEADER) if h != drop]
    src = _write(tmp_path / "in.csv", [HEADER[i] for i in keep], [[_row()[i] for i in keep]])
    assert main(["geolocate", "--input", str(src)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sard: error: missing required column") and named in err


def test_unreadable_inputs_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["geolocate", "--input", str(tmp_path / "nope.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "empty.csv").write_text("")
    assert main(["geolocate", "--input", str(tmp_path / "empty.csv")]) == 2
    assert "empty CSV" in capsys.readouterr().err
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe\x00lat")
    assert main(["geolocate", "--input", str(tmp_path / "bin.csv")]) == 2
    assert "not UTF-8" in capsys.readouterr().err


def test_fuse_one_row_per_track(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = [_row(id=i, u=950 + i, track="a") for i in range(5)]
    rows += [_row(id=9, lat="bad", track="a"), _row(id=10, yaw_deg=45, track="b")]
    src = _write(tmp_path / "in.csv", HEADER, rows)
    assert main(["geolocate", "--input", str(src), "--fuse"]) == 0
    out = _read(capsys.readouterr().out)
    assert list(out[0].keys()) == ["track", "n", "est_lat", "est_lon", "sigma_m"]
    assert [(r["track"], r["n"]) for r in out] == [("a", "5"), ("b", "1")]
    assert float(out[0]["sigma_m"]) < float(out[1]["sigma_m"])


def test_stdin_to_stdout_in_a_subprocess(tmp_path: Path) -> None:
    text = io.StringIO()
    csv.writer(text, lineterminator="\n").writerows([HEADER, _row(), _row(id=2, u=-1)])
    proc = subprocess.run(
        [sys.executable, "-m", "sard", "geolocate", "--input", "-", "--output", "-",
         "--method", "paper"],
        input=text.getvalue(), capture_output=True, text=True, timeout=110, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    out = _read(proc.stdout)
    assert [r["status"] for r in out] == ["ok", "invalid: pixel outside the image"]


def test_make_demo_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["geolocate", "--input", str(PAPER_MEASUREMENTS), "--fuse"]) == 0
    out = _read(capsys.readouterr().out)
    assert [r["n"] for r in out] == ["15"] * 4
    for r in out:
        n, e, _ = pymap3d.geodetic2ned(float(r["est_lat"]), float(r["est_lon"]), 0, *TARGET, 0)
        assert np.hypot(n, e) < 0.7


# --- calibrate ------------------------------------------------------------------------------

CAL_HEADER = ["lat", "lon", "alt_m", "yaw_deg", "gimbal_pitch_deg", "u", "v", "width",
              "height", "hfov_deg", "vfov_deg", "track"]  # fmt: skip


def _synthetic_orbit(pitch_bias: float, heading_bias: float, alt_scale: float) -> list[list[str]]:
    """Fixes of TARGET from two orbits, with angles and height reported with known errors."""
    ins = Intrinsics.from_fov(1920, 1080, 76.0, 49.0)
    rows = []
    for alt, pitch, radius in ((15.0, -90.0, 3.0), (20.0, -50.0, 15.0), (40.0, -60.0, 22.0)):
        for k in range(12):
            bearing = k * 30.0
            yaw = (bearing + 180.0) % 360  # facing the target
            n0 = radius * np.cos(np.radians(bearing))
            e0 = radius * np.sin(np.radians(bearing))
            lat, lon, _ = pymap3d.ned2geodetic(n0, e0, 0, *TARGET, 0)
            o = orientation_from_angles(yaw, gimbal_pitch_deg=pitch)
            u, v, _front = project(-n0, -e0, alt, o, ins)
            rows.append(
                [
                    f"{lat:.9f}",
                    f"{lon:.9f}",
                    f"{alt / alt_scale:.4f}",
                    f"{yaw - heading_bias:.4f}",
                    f"{pitch - pitch_bias:.4f}",
                    f"{u[0]:.3f}",
                    f"{v[0]:.3f}",
                    "1920",
                    "1080",
                    "76",
                    "49",
                    f"h{alt:.0f}",
                ]
            )
    return rows


def test_calibrate_recovers_known_biases_and_writes_the_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = _write(tmp_path / "obs.csv", CAL_HEADER, _synthetic_orbit(3.0, -2.0, 1.1))
    config = tmp_path / "sard.toml"
    config.write_text(
        '# my drone\n[camera]\n# the wide lens\nhfov_deg = 76.0\n\n[geo]\nanchor = "bottom"\n'
    )
    target = f"{TARGET[0]},{TARGET[1]}"
    rc = main(["calibrate", "--input", str(src), "--target", target, "--json",
               "--write", str(config), "--cv-by", "track"])  # fmt: skip
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    fitted = report["fitted"]
    assert fitted["gimbal_pitch_bias_deg"] == pytest.approx(3.0, abs=0.01)
    assert fitted["heading_bias_deg"] == pytest.approx(-2.0, abs=0.01)
    assert fitted["alt_scale"] == pytest.approx(1.1, abs=1e-3)
    assert report["before"]["mean_m"] > 1.0 and report["after"]["mean_m"] < 0.01
    assert len(report["holdout"]) == 3 and all(h["mean_after_m"] < 0.05 for h in report["holdout"])
    text = config.read_text()
    assert "# my drone" in text and "# the wide lens" in text  # comments survive
    cfg = load_config(config)
    assert cfg.camera.gimbal_pitch_bias_deg == pytest.approx(3.0, abs=0.01)
    assert cfg.camera.alt_scale == pytest.approx(1.1, abs=1e-3)
    assert tomllib.loads(text)["geo"]["anchor"] == "bottom"
    # The calibrated config then puts every fix on the target.
    assert main(["geolocate", "--input", str(src), "--config", str(config), "--fuse"]) == 0
    out = _read(capsys.readouterr().out)
    for r in out:
        n, e, _ = pymap3d.geodetic2ned(float(r["est_lat"]), float(r["est_lon"]), 0, *TARGET, 0)
        assert np.hypot(n, e) < 0.01


def test_calibrate_table_and_usage_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = _write(tmp_path / "obs.csv", CAL_HEADER, _synthetic_orbit(2.0, 0.0, 1.0))
    target = f"{TARGET[0]},{TARGET[1]}"
    new = str(tmp_path / "new.toml")
    rc = main(["calibrate", "--input", str(src), "--target", target,
               "--fit", "gimbal_pitch_bias_deg", "--write", new])  # fmt: skip
    assert rc == 0
    out = capsys.readouterr().out
    assert "gimbal_pitch_bias_deg  2.000" in out and "before" in out and "after" in out
    assert load_config(new).camera.gimbal_pitch_bias_deg == pytest.approx(2.0)
    assert main(["calibrate", "--input", str(src), "--target", "50.1"]) == 2
    assert "LAT,LON" in capsys.readouterr().err
    assert main(["calibrate", "--input", str(src)]) == 2
    assert "--target" in capsys.readouterr().err
    assert main(["calibrate", "--input", str(src), "--target", target, "--fit", "zoom"]) == 2
    assert "--fit" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera\n")
    assert main(["calibrate", "--input", str(src), "--target", target, "--write", str(bad)]) == 2
    assert "invalid TOML" in capsys.readouterr().err and bad.read_text() == "[camera\n"


def test_anchor_and_config_change_the_fix(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = _write(tmp_path / "in.csv", HEADER, [_row(gimbal_pitch_deg=-45)])
    results = {}
    config = tmp_path / "sard.toml"
    config.write_text('[geo]\nmethod = "paper"\ncenter_height_m = 1.5\n')
    for label, extra in (
        ("bottom", []),
        ("center", ["--anchor", "center"]),
        ("paper", ["--config", str(config)]),
        ("paper-center", ["--config", str(config), "--anchor", "center"]),
    ):
        assert main(["geolocate", "--input", str(src), *extra]) == 0
        (row,) = _read(capsys.readouterr().out)
        n, e, _ = pymap3d.geodetic2ned(
            float(row["est_lat"]), float(row["est_lon"]), 0, 50.2942, 18.6733, 0
        )
        assert float(e) == pytest.approx(0.0, abs=1e-6)
        results[label] = float(n)
    assert results["bottom"] == pytest.approx(30.0, abs=1e-3)
    assert results["center"] == pytest.approx(30.0 - 0.9, abs=1e-3)  # 0.9 m up at 45°: 0.9 m
    assert results["paper"] == pytest.approx(30.0, abs=0.05)  # centre pixel: same at −45°
    assert results["paper-center"] == pytest.approx(30.0 - 1.5, abs=0.05)  # plane 1.5 m up
    bad = tmp_path / "bad.toml"
    bad.write_text('[geo]\nmethod = "magic"\n')
    assert main(["geolocate", "--input", str(src), "--config", str(bad)]) == 2
    assert "geo.method" in capsys.readouterr().err
