"""A fixed camera mount (``camera.mount = "fixed"``): the camera's orientation is the vehicle's
attitude composed with the mount rotation (docs/geolocation.md, "Fixed mount")."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sard.config import parse_config
from sard.geo import (
    Geolocator,
    Intrinsics,
    euler_matrix,
    fixed_mount_orientation,
    intersect_ground,
    matrix_quaternion,
    orientation_from_angles,
    ray_directions,
)
from sard.service.poses import camera_pose
from sard.telemetry.buffer import Pose, quat_from_euler_deg

yaw = st.floats(-179.0, 179.0)
mount_pitch = st.floats(-90.0, 0.0)
tilt = st.floats(-20.0, 20.0)
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
INTRINSICS = Intrinsics.from_config(parse_config({}).camera)


def _vehicle_q(yaw_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    return matrix_quaternion(euler_matrix(yaw_deg, pitch_deg, roll_deg))


def _boresight(o: object) -> np.ndarray:
    return np.asarray(o.optical_to_ned[0] @ np.array([0.0, 0.0, 1.0]))  # type: ignore[attr-defined]


@SETTINGS
@given(yaw, st.floats(-45.0, 45.0), st.floats(-180.0, 180.0))
def test_a_level_vehicle_with_mount_pitch_minus_90_looks_straight_down(
    heading: float, mount_roll: float, mount_yaw: float
) -> None:
    # roll (about the boresight) and yaw of the mount turn the image about a nadir boresight
    o = fixed_mount_orientation(
        _vehicle_q(heading), mount_pitch_deg=-90.0, mount_roll_deg=mount_roll,
        mount_yaw_deg=mount_yaw,
    )  # fmt: skip
    assert _boresight(o) == pytest.approx([0.0, 0.0, 1.0], abs=1e-9)
    # with neither, image-up points along the nose (the pre-mount default: nadir, heading up)
    plain = fixed_mount_orientation(_vehicle_q(heading))
    assert plain.heading_deg[0] == pytest.approx(heading, abs=1e-6)


@SETTINGS
@given(yaw, mount_pitch)
def test_on_a_level_vehicle_it_equals_a_gimbal_at_that_pitch_along_the_heading(
    heading: float, pitch: float
) -> None:
    fixed = fixed_mount_orientation(_vehicle_q(heading), mount_pitch_deg=pitch)
    gimbal = orientation_from_angles(heading, gimbal_pitch_deg=pitch)  # earth frame
    assert fixed.matrix == pytest.approx(gimbal.matrix, abs=1e-9)


@SETTINGS
@given(st.tuples(yaw, tilt, tilt), st.tuples(mount_pitch, tilt, st.floats(-90.0, 90.0)))
def test_it_is_the_body_frame_composition(
    vehicle: tuple[float, float, float], mount: tuple[float, float, float]
) -> None:
    """The quaternion path of the daemon and the Euler path of `gimbal_frame = "body"` agree."""
    (heading, pitch, roll), (m_pitch, m_roll, m_yaw) = vehicle, mount
    fixed = fixed_mount_orientation(
        _vehicle_q(heading, pitch, roll),
        mount_pitch_deg=m_pitch,
        mount_roll_deg=m_roll,
        mount_yaw_deg=m_yaw,
    )
    body = orientation_from_angles(
        heading, pitch, roll, gimbal_pitch_deg=m_pitch, gimbal_roll_deg=m_roll,
        gimbal_yaw_deg=m_yaw, gimbal_frame="body",
    )  # fmt: skip
    assert fixed.matrix == pytest.approx(body.matrix, abs=1e-9)


@SETTINGS
@given(yaw, st.floats(-60.0, 60.0), tilt, tilt, st.floats(-85.0, -30.0))
def test_yawing_the_vehicle_turns_the_ground_point_about_the_drone(
    heading: float, turn: float, pitch: float, roll: float, m_pitch: float
) -> None:
    u, v = np.array([300.0, 960.0, 1500.0]), np.array([700.0, 540.0, 900.0])

    def ground(h: float) -> np.ndarray:
        o = fixed_mount_orientation(_vehicle_q(h, pitch, roll), mount_pitch_deg=m_pitch)
        o = type(o)(np.repeat(o.matrix, 3, axis=0))
        north, east, hit = intersect_ground(ray_directions(INTRINSICS, u, v, o), 30.0)
        assert hit.all()
        return np.stack([north, east], axis=-1)

    before, after = ground(heading), ground(heading + turn)
    c, s = np.cos(np.radians(turn)), np.sin(np.radians(turn))
    rotated = before @ np.array([[c, s], [-s, c]])  # (n, e) turned clockwise by `turn`
    assert after == pytest.approx(rotated, abs=1e-6 * (1 + np.abs(before).max()))


@SETTINGS
@given(st.floats(-15.0, 15.0), st.floats(-70.0, -20.0))
def test_the_vehicle_nosing_down_tilts_the_camera_as_much(nose: float, m_pitch: float) -> None:
    o = fixed_mount_orientation(_vehicle_q(0.0, nose), mount_pitch_deg=m_pitch)
    assert o.pitch_deg[0] == pytest.approx(m_pitch + nose, abs=1e-9)


def _pose(q: tuple[float, float, float, float], gimbal_q: tuple[float, ...] | None) -> Pose:
    return Pose(
        t=0.0, lat_deg=50.0, lon_deg=18.0, alt_rel_m=30.0, alt_amsl_m=290.0, q=q,
        yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0, gimbal_q=gimbal_q,  # type: ignore[arg-type]
        gimbal_yaw_deg=None, gimbal_pitch_deg=None, gimbal_roll_deg=None,
        fix_type=3, satellites=12, age_s=0.0,
    )  # fmt: skip


def test_the_daemon_uses_the_mount_and_never_a_gimbal_on_a_fixed_mount() -> None:
    cfg = parse_config({"camera": {"mount": "fixed", "mount_pitch_deg": -60.0}})
    geo = Geolocator.from_config(cfg.geo, cfg.camera)
    q = quat_from_euler_deg(90.0, 0.0, 0.0)
    nadir_gimbal = quat_from_euler_deg(0.0, -90.0, 0.0)
    for gimbal_q in (None, nadir_gimbal):  # a gimbal reporting anyway changes nothing
        cam = camera_pose(_pose(q, gimbal_q), geo)
        assert cam.orientation.pitch_deg[0] == pytest.approx(-60.0, abs=1e-9)
        assert cam.orientation.heading_deg[0] == pytest.approx(90.0, abs=1e-9)


def test_the_mount_angles_are_bounded_and_documented() -> None:
    from sard.errors import ConfigError

    for bad in ({"mount_pitch_deg": 10.0}, {"mount_pitch_deg": -91.0}, {"mount": "wing"},
                {"mount_roll_deg": 91.0}, {"mount_yaw_deg": 181.0}):  # fmt: skip
        with pytest.raises(ConfigError):
            parse_config({"camera": bad})
    assert parse_config({}).camera.mount == "gimbal"  # today's behaviour by default
