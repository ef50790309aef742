"""The ray cast: inverse of an independent forward projection, agreement with the paper at
nadir, and a status for every fix that cannot be made."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pymap3d
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from sard.geo import (
    STATUS_INVALID,
    STATUS_NO_INTERSECTION,
    STATUS_OK,
    Intrinsics,
    box_anchor,
    ground_fix,
    orientation_from_angles,
    project,
)

LAT, LON = 50.2942, 18.6733


def _test_side_rotation(c: dict[str, Any]) -> np.ndarray:
    """Mount → NED written from the issue's text with scipy, independent of sard.geo.frames."""

    def zyx(a: float, b: float, g: float) -> np.ndarray:
        return np.asarray(Rotation.from_euler("ZYX", [a, b, g], degrees=True).as_matrix())

    if c["frame"] == "earth":
        return zyx(c["yaw"] + c["gy"], c["gp"], c["gr"])
    return np.asarray(zyx(c["yaw"], c["pitch"], c["roll"]) @ zyx(c["gy"], c["gp"], c["gr"]))


def _test_side_project(
    p_ned: np.ndarray, r_mount: np.ndarray, k: np.ndarray, dist: np.ndarray
) -> tuple[float, float, float]:
    fwd, right, down = r_mount.T @ p_ned
    optical = np.array([[right, down, fwd]])
    uv, _ = cv2.projectPoints(optical, np.zeros(3), np.zeros(3), k, dist)
    return float(uv[0, 0, 0]), float(uv[0, 0, 1]), float(fwd)


camera_cases: st.SearchStrategy[dict[str, Any]] = st.fixed_dictionaries(
    {
        "yaw": st.floats(-180, 180),
        "pitch": st.floats(-25, 25),
        "roll": st.floats(-25, 25),
        "gp": st.floats(-90, -15),
        "gy": st.floats(-40, 40),
        "gr": st.floats(-10, 10),
        "frame": st.sampled_from(["earth", "body"]),
        "alt": st.floats(5, 400),
        "width": st.integers(320, 4000),
        "aspect": st.floats(0.5, 1.0),
        "hfov": st.floats(30, 100),
        "fy_ratio": st.floats(0.95, 1.05),
        "pp_shift": st.floats(-0.05, 0.05),
        "k1": st.floats(-0.1, 0.1),
        "k2": st.floats(-0.02, 0.02),
        "p": st.floats(-1e-3, 1e-3),
        "distorted": st.booleans(),
        "dn": st.floats(-0.5, 0.5),
        "de": st.floats(-0.5, 0.5),
    }
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(camera_cases)
def test_ray_cast_inverts_projection_to_a_millimetre(c: dict[str, Any]) -> None:
    w = int(c["width"])
    h = int(w * c["aspect"])
    fx = (w / 2) / np.tan(np.radians(c["hfov"] / 2))
    fy = fx * c["fy_ratio"]
    ppx, ppy = w / 2 + c["pp_shift"] * w, h / 2 - c["pp_shift"] * h
    dist = (c["k1"], c["k2"], c["p"], -c["p"]) if c["distorted"] else ()
    k = np.array([[fx, 0, ppx], [0, fy, ppy], [0, 0, 1.0]])
    r = _test_side_rotation(c)
    bore = r[:, 0]
    assume(bore[2] > 0.25)  # the boresight meets the ground within ~4 heights
    centre = bore * c["alt"] / bore[2]
    ground = np.array([centre[0] + c["dn"] * c["alt"], centre[1] + c["de"] * c["alt"], c["alt"]])
    u, v, fwd = _test_side_project(ground, r, k, np.asarray(dist, dtype=float))
    assume(fwd > 0 and 0 <= u <= w and 0 <= v <= h)
    assume(ground[2] / np.linalg.norm(ground) > 0.05)  # 3° below the horizon at least

    ins = Intrinsics.from_focal(w, h, fx, fy, ppx=ppx, ppy=ppy, distortion=dist)
    o = orientation_from_angles(
        c["yaw"], c["pitch"], c["roll"], gimbal_pitch_deg=c["gp"], gimbal_yaw_deg=c["gy"],
        gimbal_roll_deg=c["gr"], gimbal_frame=c["frame"],
    )  # fmt: skip
    fix = ground_fix(LAT, LON, c["alt"], u, v, orientation=o, intrinsics=ins)
    assert fix.status[0] == STATUS_OK, fix.reason[0]
    assert np.hypot(fix.north_m[0] - ground[0], fix.east_m[0] - ground[1]) < 1e-3
    # the target, on the ground, seen from the camera at its height (`alt` above that ground)
    n, e, _ = pymap3d.geodetic2ned(fix.est_lat[0], fix.est_lon[0], 0.0, LAT, LON, c["alt"])
    assert np.hypot(n - ground[0], e - ground[1]) < 1e-3  # (d: less the Earth's curvature)
    # And sard's own forward projection agrees with the test's.
    pu, pv, front = project(ground[0], ground[1], ground[2], o, ins)
    assert front[0]
    assert np.hypot(pu[0] - u, pv[0] - v) < 1e-6 * max(w, 1)


def test_the_fix_is_converted_from_the_camera_at_its_height() -> None:
    """At 6 km a 45° ray meets the ground 6 km out: converted from a tangent plane at height 0
    the latitude was ~6 m short (height/R of the range); from the camera it is exact."""
    ins = Intrinsics.from_fov(1920, 1080, 70.0, 43.0)
    o = orientation_from_angles(0.0, 0.0, 0.0, gimbal_pitch_deg=-45.0, gimbal_frame="earth")
    fix = ground_fix(LAT, LON, 6000.0, 960, 540, orientation=o, intrinsics=ins, max_range_m=1e4)
    assert fix.status[0] == STATUS_OK
    assert fix.north_m[0] == pytest.approx(6000.0, abs=1e-6)
    n, e, _ = pymap3d.geodetic2ned(fix.est_lat[0], fix.est_lon[0], 0.0, LAT, LON, 6000.0)
    assert np.hypot(n - 6000.0, e) < 0.01


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.floats(0, 360),
    st.floats(10, 120),
    st.floats(-0.1, 0.1),
    st.floats(-0.1, 0.1),
    st.floats(-60, 60),
)
def test_nadir_level_camera_matches_the_paper(
    yaw: float, alt: float, fu: float, fv: float, lat: float
) -> None:
    ins = Intrinsics.from_fov(1920, 1080, 76.0, 49.0)
    u, v = 960 + fu * 960, 540 + fv * 540
    o = orientation_from_angles(yaw, gimbal_pitch_deg=-90.0)
    cam = ground_fix(lat, LON, alt, u, v, orientation=o, intrinsics=ins)
    pap = ground_fix(lat, LON, alt, u, v, orientation=o, intrinsics=ins, method="paper")
    assert cam.north_m == pytest.approx(pap.north_m, abs=1e-9)
    assert cam.east_m == pytest.approx(pap.east_m, abs=1e-9)
    n, e, _ = pymap3d.geodetic2ned(cam.est_lat, cam.est_lon, 0, pap.est_lat, pap.est_lon, 0)
    # Only the metres → degrees step differs: the circumference constant vs WGS84 radii
    # (0.08 % at the paper's 50° N, 0.7 % at the equator).
    offset = float(np.hypot(cam.north_m[0], cam.east_m[0]))
    assert np.hypot(n, e)[0] < 0.01 * offset + 1e-3
    if 40 <= abs(lat) <= 60:
        assert np.hypot(n, e)[0] < 0.025


def test_status_for_every_bad_fix_and_the_rest_go_on() -> None:
    ins = Intrinsics.from_fov(1920, 1080, 76.0, 49.0)
    lat = np.array([LAT, np.nan, 91.0, LAT, LAT, LAT, LAT, LAT])
    alt = np.array([30.0, 30, 30, 0, 30, 30, 30, 30])
    u = np.array([960.0, 960, 960, 960, 2000, 960, 960, 960])
    v = np.array([540.0, 540, 540, 540, 540, 100, 540, 540])
    gp = np.array([-45.0, -45, -45, -45, -45, 0, -0.5, -45])
    o = orientation_from_angles(0.0, gimbal_pitch_deg=gp)
    fix = ground_fix(lat, LON, alt, u, v, orientation=o, intrinsics=ins)
    assert fix.status_text() == [
        "ok",
        "invalid: non-finite input",
        "invalid: |lat| > 90",
        "invalid: alt_m <= 0",
        "invalid: pixel outside the image",
        "no_intersection",
        "no_intersection",
        "ok",
    ]
    assert fix.reason[5] == "ray at or above the horizon"
    assert fix.reason[6].startswith("beyond max_range_m")
    bad = fix.status != STATUS_OK
    assert np.isnan(fix.est_lat[bad]).all() and np.isfinite(fix.est_lat[~bad]).all()
    assert fix.cov.shape == (8, 2, 2) and np.isfinite(fix.sigma_m[~bad]).all()
    assert (fix.status[[1, 2, 3, 4]] == STATUS_INVALID).all()
    assert (fix.status[[5, 6]] == STATUS_NO_INTERSECTION).all()
    # At −45° from 30 m the centre pixel is 30 m ahead (north at yaw 0).
    assert fix.north_m[0] == pytest.approx(30.0) and fix.east_m[0] == pytest.approx(0.0, abs=1e-9)
    o45 = orientation_from_angles(0.0, gimbal_pitch_deg=-45.0)
    far = ground_fix(LAT, LON, 30.0, 960, 540, orientation=o45, intrinsics=ins, max_range_m=20.0)
    assert far.status_text() == ["no_intersection"]
    level = ground_fix(
        LAT, LON, 30.0, 960, 540, orientation=orientation_from_angles(0.0, gimbal_pitch_deg=0.0),
        intrinsics=ins, method="paper",
    )  # fmt: skip
    assert level.status_text() == ["no_intersection"]


def test_anchor_centre_is_above_the_ground() -> None:
    ins = Intrinsics.from_fov(1920, 1080, 76.0, 49.0)
    o = orientation_from_angles(0.0, gimbal_pitch_deg=-45.0)
    box = [[900.0, 500.0, 1020.0, 580.0]]
    u, v, h = box_anchor(box, "center", 0.9)
    assert (u[0], v[0], h) == (960.0, 540.0, 0.9)
    u_b, v_b, h_b = box_anchor(box, "bottom")
    assert (u_b[0], v_b[0], h_b) == (960.0, 580.0, 0.0)
    on_ground = ground_fix(LAT, LON, 30.0, u, v, orientation=o, intrinsics=ins)
    raised = ground_fix(LAT, LON, 30.0, u, v, orientation=o, intrinsics=ins, target_height_m=h)
    assert on_ground.north_m[0] - raised.north_m[0] == pytest.approx(0.9)  # 45°: 1:1
    with pytest.raises(ValueError, match="anchor"):
        box_anchor(box, "top")


def test_vectorised_over_many_fixes_matches_one_by_one() -> None:
    rng = np.random.default_rng(1)
    n = 200
    ins = Intrinsics.from_fov(1920, 1080, 76.0, 49.0)
    yaw, gp = rng.uniform(0, 360, n), rng.uniform(-90, -30, n)
    u, v, alt = rng.uniform(0, 1920, n), rng.uniform(0, 1080, n), rng.uniform(10, 100, n)
    o = orientation_from_angles(yaw, gimbal_pitch_deg=gp)
    many = ground_fix(LAT, LON, alt, u, v, orientation=o, intrinsics=ins)
    for i in (0, 57, 199):
        one = ground_fix(
            LAT, LON, alt[i], u[i], v[i],
            orientation=orientation_from_angles(yaw[i], gimbal_pitch_deg=gp[i]), intrinsics=ins,
        )  # fmt: skip
        assert one.est_lat[0] == pytest.approx(many.est_lat[i], abs=1e-12)
        assert one.sigma_m[0] == pytest.approx(many.sigma_m[i])
