"""`Geolocator`: the config sections mapped onto the pure functions, as the daemon calls them."""

from __future__ import annotations

import numpy as np
import pytest

from sard.config.camera import CameraConfig
from sard.config.geo import GeoConfig
from sard.geo import (
    FlatTerrain,
    Geolocator,
    Intrinsics,
    ground_fix,
    height_above_ground,
    matrix_quaternion,
    orientation_from_angles,
)

LAT, LON = 50.2942, 18.6733


def test_daemon_path_quaternions_boxes_and_fusion() -> None:
    geo = Geolocator.from_config(GeoConfig(anchor="center"), CameraConfig())
    vehicle_q = matrix_quaternion(orientation_from_angles(40.0, 5.0, -3.0, gimbal_pitch_deg=0.0,
                                                          gimbal_frame="body").matrix)  # fmt: skip
    gimbal_forward_q = matrix_quaternion(
        orientation_from_angles(0.0, gimbal_pitch_deg=-60.0).matrix
    )
    orient = geo.orientation_from_quaternions(
        np.repeat(gimbal_forward_q, 3, axis=0), np.repeat(vehicle_q, 3, axis=0),
        gimbal_frame="forward",
    )  # fmt: skip
    assert orient.heading_deg == pytest.approx([40.0] * 3)
    assert orient.pitch_deg == pytest.approx([-60.0] * 3)
    boxes = np.array([[900, 500, 1000, 600], [950, 520, 990, 580], [0, 0, 5000, 5000]], float)
    fixes = geo.fix_boxes(LAT, LON, 40.0, boxes, orient)
    assert fixes.status_text()[:2] == ["ok", "ok"]
    assert fixes.status_text()[2] == "invalid: pixel outside the image"  # its centre is
    # The box centre is taken 0.9 m above the ground (anchor = center).
    manual = ground_fix(LAT, LON, 40.0, 950.0, 550.0, orientation=orient,
                        intrinsics=Intrinsics.from_fov(1920, 1080, 76.0, 49.0),
                        target_height_m=0.9)  # fmt: skip
    assert fixes.est_lat[0] == pytest.approx(manual.est_lat[0], abs=1e-12)
    fused = geo.fuse(fixes)
    assert (fused.n_used, fused.n_rejected) == (2, 1)
    assert np.isfinite(fused.lat) and fused.sigma_m > 0


def test_calibration_and_lens_come_from_the_camera_section() -> None:
    cam = CameraConfig(gimbal_pitch_bias_deg=5.0, heading_bias_deg=-2.0, alt_scale=1.5,
                       fx=1000.0, fy=1000.0, ppx=950.0, ppy=530.0,
                       distortion=[-0.05, 0.01, 0.0, 0.0])  # fmt: skip
    geo = Geolocator.from_config(GeoConfig(), cam)
    o = geo.orientation_from_angles(10.0, gimbal_pitch_deg=-50.0)
    assert o.pitch_deg[0] == pytest.approx(-45.0)
    assert o.heading_deg[0] == pytest.approx(8.0)
    q = geo.orientation_from_quaternions(matrix_quaternion(
        orientation_from_angles(10.0, gimbal_pitch_deg=-50.0).matrix))  # fmt: skip
    assert q.matrix == pytest.approx(o.matrix)
    ins = geo.intrinsics
    assert ins.distortion == (-0.05, 0.01, 0.0, 0.0)
    u = np.array([10.0, 950.0, 1900.0])
    v = np.array([10.0, 530.0, 1070.0])
    x, y = ins.normalise(u, v)
    assert x[1] == pytest.approx(0.0) and y[1] == pytest.approx(0.0)
    uu, vv = ins.denormalise(x, y)
    assert uu == pytest.approx(u, abs=1e-6) and vv == pytest.approx(v, abs=1e-6)
    # alt_scale multiplies the height: at nadir the offsets scale with it.
    nadir = geo.orientation_from_angles(0.0, gimbal_pitch_deg=-90.0 - 5.0)
    a = geo.fix_pixels(LAT, LON, 20.0, 1500.0, 530.0, orientation=nadir)
    plain = ground_fix(LAT, LON, 30.0, 1500.0, 530.0, orientation=nadir, intrinsics=ins)
    assert a.east_m[0] == pytest.approx(plain.east_m[0])


def test_datum_and_terrain() -> None:
    geo = Geolocator.from_config(GeoConfig(datum="amsl", ground_elevation_m=250.0), CameraConfig())
    assert geo.height_above_ground(LAT, LON, amsl_alt_m=[300.0, 260.0]) == pytest.approx([50, 10])
    rel = Geolocator.from_config(GeoConfig(), CameraConfig())
    assert rel.height_above_ground(LAT, LON, relative_alt_m=42.0) == pytest.approx([42.0])
    assert FlatTerrain(12.0).elevation_m([1.0, 2.0], 3.0) == pytest.approx([12.0, 12.0])
    with pytest.raises(ValueError, match="amsl_alt_m"):
        height_above_ground("amsl", relative_alt_m=3.0)
    with pytest.raises(ValueError, match="relative_alt_m"):
        height_above_ground("relative", amsl_alt_m=3.0)


def test_config_bounds_reject_nonsense() -> None:
    with pytest.raises(ValueError, match="center_height_m"):
        GeoConfig(center_height_m=-1.0)
    with pytest.raises(ValueError, match="fusion_gate_chi2"):
        GeoConfig(fusion_gate_chi2=0.0)
    with pytest.raises(ValueError, match="distortion"):
        Intrinsics.from_focal([640, 800], 480, 500.0, 500.0, distortion=(0.1, 0.0, 0.0, 0.0))
