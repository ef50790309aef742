"""Conventions of sard.geo.frames: the rotations say what docs/geolocation.md says they do."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sard.geo import (
    OPTICAL_TO_MOUNT,
    euler_matrix,
    matrix_quaternion,
    orientation_from_angles,
    orientation_from_quaternions,
    quaternion_matrix,
    quaternion_yaw_deg,
)

angle = st.floats(-179.0, 179.0)
tilt = st.floats(-60.0, 60.0)


def _boresight(matrix: np.ndarray) -> np.ndarray:
    return np.asarray(matrix[0] @ OPTICAL_TO_MOUNT @ np.array([0.0, 0.0, 1.0]))


def test_axes_follow_the_documented_conventions() -> None:
    # Level camera, nose east: the boresight points east, image right points south.
    o = orientation_from_angles(90.0, gimbal_pitch_deg=0.0)
    assert _boresight(o.matrix) == pytest.approx([0, 1, 0], abs=1e-12)
    right = o.optical_to_ned[0] @ np.array([1.0, 0.0, 0.0])
    assert right == pytest.approx([-1, 0, 0], abs=1e-12)
    # Nadir, heading north: boresight down, image right east, image up north (the paper's frame).
    o = orientation_from_angles(0.0, gimbal_pitch_deg=-90.0)
    assert _boresight(o.matrix) == pytest.approx([0, 0, 1], abs=1e-12)
    assert o.optical_to_ned[0] @ np.array([1.0, 0, 0]) == pytest.approx([0, 1, 0], abs=1e-12)
    assert o.optical_to_ned[0] @ np.array([0, -1.0, 0]) == pytest.approx([1, 0, 0], abs=1e-12)
    # Nose up: pitch +10 raises the boresight (negative down component).
    assert _boresight(orientation_from_angles(0.0, gimbal_pitch_deg=10.0).matrix)[2] < 0
    # Right wing down: roll +10 in body frame tilts image right downwards.
    o = orientation_from_angles(0.0, 0.0, 10.0, gimbal_pitch_deg=0.0, gimbal_frame="body")
    assert (o.optical_to_ned[0] @ np.array([1.0, 0, 0]))[2] > 0


def test_earth_frame_gimbal_ignores_vehicle_tilt_body_frame_does_not() -> None:
    earth = orientation_from_angles(30.0, 12.0, -7.0, gimbal_pitch_deg=-45.0)
    level = orientation_from_angles(30.0, gimbal_pitch_deg=-45.0)
    assert earth.matrix == pytest.approx(level.matrix, abs=1e-12)
    body = orientation_from_angles(30.0, 12.0, -7.0, gimbal_pitch_deg=-45.0, gimbal_frame="body")
    assert body.pitch_deg[0] == pytest.approx(-33.0, abs=1.0)  # nose-up 12° lifts the camera


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(angle, st.floats(-89.0, 89.0), angle)
def test_quaternion_round_trip(yaw: float, pitch: float, roll: float) -> None:
    r = euler_matrix(yaw, pitch, roll)
    q = matrix_quaternion(r)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    assert quaternion_matrix(q) == pytest.approx(r, abs=1e-12)
    assert quaternion_matrix(-q) == pytest.approx(r, abs=1e-12)
    assert quaternion_yaw_deg(q)[0] == pytest.approx(yaw, abs=1e-9)
    assert r[0] @ r[0].T == pytest.approx(np.eye(3), abs=1e-12)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    yaw=angle,
    pitch=tilt,
    roll=tilt,
    g_pitch=st.floats(-90.0, 0.0),
    g_yaw=st.floats(-30.0, 30.0),
    g_roll=st.floats(-20.0, 20.0),
)
def test_quaternion_builder_matches_angle_builder(
    *, yaw: float, pitch: float, roll: float, g_pitch: float, g_yaw: float, g_roll: float
) -> None:
    vehicle_q = matrix_quaternion(euler_matrix(yaw, pitch, roll))
    # Earth-frame gimbal: "north" quaternion = absolute; "forward" = yaw relative to the nose.
    expected = orientation_from_angles(
        yaw, pitch, roll, gimbal_pitch_deg=g_pitch, gimbal_yaw_deg=g_yaw, gimbal_roll_deg=g_roll
    ).matrix
    north_q = matrix_quaternion(euler_matrix(yaw + g_yaw, g_pitch, g_roll))
    forward_q = matrix_quaternion(euler_matrix(g_yaw, g_pitch, g_roll))
    got_north = orientation_from_quaternions(north_q).matrix
    got_forward = orientation_from_quaternions(forward_q, vehicle_q, gimbal_frame="forward").matrix
    assert got_north == pytest.approx(expected, abs=1e-9)
    assert got_forward == pytest.approx(expected, abs=1e-9)
    # Body-relative gimbal quaternion.
    body = orientation_from_angles(
        yaw, pitch, roll, gimbal_pitch_deg=g_pitch, gimbal_yaw_deg=g_yaw, gimbal_roll_deg=g_roll,
        gimbal_frame="body",
    ).matrix  # fmt: skip
    got_body = orientation_from_quaternions(forward_q, vehicle_q, gimbal_frame="body").matrix
    assert got_body == pytest.approx(body, abs=1e-9)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(angle, st.floats(-130.0, -1.0), st.floats(-10.0, 10.0), st.floats(-10.0, 10.0))
def test_heading_pitch_and_biases(yaw: float, g_pitch: float, hb: float, pb: float) -> None:
    o = orientation_from_angles(yaw, gimbal_pitch_deg=g_pitch)
    # Continuous through the nadir: −100° is 10° past it, looking back (not −80° turned round).
    assert o.pitch_deg[0] == pytest.approx(g_pitch, abs=1e-9)
    assert ((o.heading_deg[0] - yaw + 180) % 360 - 180) == pytest.approx(0.0, abs=1e-9)
    # A bias on the quaternion path equals the bias added to the angles (no gimbal roll).
    q = matrix_quaternion(o.matrix)
    biased = orientation_from_quaternions(q, heading_bias_deg=hb, gimbal_pitch_bias_deg=pb)
    expected = orientation_from_angles(
        yaw, gimbal_pitch_deg=g_pitch, heading_bias_deg=hb, gimbal_pitch_bias_deg=pb
    )
    assert biased.matrix == pytest.approx(expected.matrix, abs=1e-9)


def test_vectorised_shapes_and_bad_quaternions() -> None:
    o = orientation_from_angles(np.zeros(5), gimbal_pitch_deg=-60.0)
    assert o.matrix.shape == (5, 3, 3)
    o = orientation_from_angles(0.0, np.zeros(4), gimbal_pitch_deg=-60.0)
    assert len(o) == 4
    assert np.isnan(quaternion_matrix([0.0, 0.0, 0.0, 0.0])).all()
    with pytest.raises(ValueError, match="4 components"):
        quaternion_matrix([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="vehicle quaternion"):
        orientation_from_quaternions([1.0, 0, 0, 0], gimbal_frame="forward")
