"""The pose ring buffer: interpolation, slerp, staleness and rejection (pure, no I/O)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sard.telemetry.buffer import (
    GpsSample,
    PoseBuffer,
    PoseUnavailable,
    PositionSample,
    Quat,
    euler_deg,
    normalize,
    quat_from_euler_deg,
    slerp,
)

angles = st.tuples(st.floats(0, 359.9), st.floats(-85, 85), st.floats(-179, 179))


def _angle_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def _buffer(**kw: float | bool) -> PoseBuffer:
    buf = PoseBuffer(horizon_s=10.0, staleness_s=0.5, **kw)  # type: ignore[arg-type]
    for i in range(11):
        t = 100.0 + 0.1 * i
        buf.add_position(t, PositionSample(50.0 + 1e-5 * i, 18.0 + 2e-5 * i, 30.0 + i, 300.0 + i))
        buf.add_attitude(t, quat_from_euler_deg(10.0 * i, 0.0, 0.0))
        buf.add_gimbal(t, quat_from_euler_deg(5.0 * i, -45.0, 0.0))
        buf.add_gps(t, GpsSample(3, 12))
    return buf


@given(ypr=angles)
def test_euler_round_trip(ypr: tuple[float, float, float]) -> None:
    yaw, pitch, roll = euler_deg(quat_from_euler_deg(*ypr))
    assert _angle_diff(yaw, ypr[0]) < 1e-6 and abs(pitch - ypr[1]) < 1e-6
    assert _angle_diff(roll, ypr[2]) < 1e-6


@given(a=angles, b=angles, k=st.floats(0, 1))
def test_slerp_is_unit_and_hits_its_ends(
    a: tuple[float, float, float], b: tuple[float, float, float], k: float
) -> None:
    qa, qb = quat_from_euler_deg(*a), quat_from_euler_deg(*b)
    q = slerp(qa, qb, k)
    assert math.isclose(math.sqrt(sum(c * c for c in q)), 1.0, abs_tol=1e-9)
    for end, want in ((0.0, qa), (1.0, qb)):
        got = slerp(qa, qb, end)
        assert abs(abs(sum(x * y for x, y in zip(got, want, strict=True))) - 1.0) < 1e-9


@given(y0=st.floats(0, 359), dy=st.floats(-170, 170), k=st.floats(0, 1))
def test_slerp_of_pure_yaw_is_linear_in_yaw(y0: float, dy: float, k: float) -> None:
    q = slerp(quat_from_euler_deg(y0, 0, 0), quat_from_euler_deg(y0 + dy, 0, 0), k)
    assert _angle_diff(euler_deg(q)[0], y0 + k * dy) < 1e-4  # nlerp below 3.6°: ~1e-6°


def test_pose_interpolates_between_samples() -> None:
    pose = _buffer().pose_at(100.25)
    assert pose.lat_deg == pytest.approx(50.0 + 2.5e-5, abs=1e-12)
    assert pose.lon_deg == pytest.approx(18.0 + 5e-5, abs=1e-12)
    assert pose.alt_rel_m == pytest.approx(32.5) and pose.alt_amsl_m == pytest.approx(302.5)
    assert pose.yaw_deg == pytest.approx(25.0, abs=1e-6)
    assert pose.gimbal_yaw_deg == pytest.approx(12.5, abs=1e-6)
    assert pose.gimbal_pitch_deg == pytest.approx(-45.0, abs=1e-6)
    assert pose.age_s == pytest.approx(0.05, abs=1e-9)
    assert (pose.fix_type, pose.satellites) == (3, 12)


def test_staleness_refuses_with_the_stream_and_reason() -> None:
    buf = _buffer()
    assert buf.pose_at(101.4).lat_deg == pytest.approx(50.0001)  # newest held 0.4 s
    with pytest.raises(PoseUnavailable, match=r"position: newest sample is 0\.600 s"):
        buf.pose_at(101.6)
    with pytest.raises(PoseUnavailable, match="oldest sample"):
        buf.pose_at(99.0)
    with pytest.raises(PoseUnavailable, match="t is not finite"):
        buf.pose_at(math.nan)


def test_no_bridging_across_a_gap() -> None:
    buf = PoseBuffer(staleness_s=0.5, require_gimbal=False)
    for t, lat in ((0.0, 50.0), (2.0, 51.0)):
        buf.add_position(t, PositionSample(lat, 18.0, 30.0, 300.0))
        buf.add_attitude(t, (1.0, 0.0, 0.0, 0.0))
        buf.add_gps(t, GpsSample(3, 10))
    assert buf.pose_at(0.3).lat_deg == 50.0  # held, not 50.15
    assert buf.pose_at(1.8).lat_deg == 51.0
    with pytest.raises(PoseUnavailable, match=r"nearest sample is 1\.000 s"):
        buf.pose_at(1.0)
    assert buf.pose_at(0.3).gimbal_q is None  # no gimbal required, none seen


def test_gps_fix_and_gimbal_are_required() -> None:
    buf = _buffer()
    buf.add_gps(101.05, GpsSample(1, 0))
    with pytest.raises(PoseUnavailable, match="gps: fix type 1 < 3"):
        buf.pose_at(101.05)
    with pytest.raises(PoseUnavailable, match="gimbal: no sample"):
        _no_gimbal().pose_at(0.0)


def test_a_fixed_mount_never_reads_the_gimbal_stream() -> None:
    """``camera.mount = "fixed"``: ``require_gimbal`` does not apply, and a gimbal that reports
    (or stopped reporting) neither refuses a pose nor turns it."""
    fixed, on_gimbal = PoseBuffer(gimbal=False), PoseBuffer(require_gimbal=False)
    for buf in (fixed, on_gimbal):
        buf.add_gimbal(-5.0, quat_from_euler_deg(0.0, -45.0, 0.0))  # stale, long before t
        buf.add_position(0.0, PositionSample(50.0, 18.0, 30.0, 300.0))
        buf.add_attitude(0.0, (1.0, 0.0, 0.0, 0.0))
        buf.add_gps(0.0, GpsSample(3, 10))
    assert fixed.pose_at(0.0).gimbal_q is None
    with pytest.raises(PoseUnavailable, match="gimbal"):
        on_gimbal.pose_at(0.0)  # on a gimbal, one seen and gone refuses the pose


def _no_gimbal() -> PoseBuffer:
    buf = PoseBuffer(require_gimbal=True)
    buf.add_position(0.0, PositionSample(50.0, 18.0, 30.0, 300.0))
    buf.add_attitude(0.0, (1.0, 0.0, 0.0, 0.0))
    buf.add_gps(0.0, GpsSample(3, 10))
    return buf


def test_antimeridian_interpolation() -> None:
    buf = PoseBuffer(require_gimbal=False)
    for t, lon in ((0.0, 179.9999), (0.2, -179.9999)):
        buf.add_position(t, PositionSample(0.5, lon, 10.0, 10.0))
        buf.add_attitude(t, (1.0, 0.0, 0.0, 0.0))
        buf.add_gps(t, GpsSample(3, 10))
    assert abs(abs(buf.pose_at(0.1).lon_deg) - 180.0) < 1e-9


@pytest.mark.parametrize(
    "q",
    [
        (math.nan, 0.0, 0.0, 0.0),
        (math.inf, 0.0, 0.0, 0.0),
        (3.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0, 0.0),
    ],
)
def test_corrupt_quaternions_are_rejected_and_counted(q: Quat) -> None:
    buf = PoseBuffer()
    assert normalize(q) is None
    assert not buf.add_attitude(1.0, q) and not buf.add_gimbal(1.0, q)
    assert buf.attitude.rejected == 1 and buf.gimbal.rejected == 1 and len(buf.attitude) == 0


@pytest.mark.parametrize(
    "s",
    [
        PositionSample(95.0, 0.1, 0, 0),
        PositionSample(10.0, 190.0, 0, 0),
        PositionSample(10.0, 10.0, math.nan, 0),
        PositionSample(0.0, 0.0, 10, 10),
        PositionSample(10.0, 10.0, 0, 1e6),
    ],
)
def test_impossible_positions_are_rejected(s: PositionSample) -> None:
    buf = PoseBuffer()
    assert not buf.add_position(1.0, s) and buf.position.rejected == 1


def test_ring_is_pruned_to_its_horizon_and_refuses_time_travel() -> None:
    buf = PoseBuffer(horizon_s=1.0)
    for i in range(100):
        buf.add_gps(i * 0.1, GpsSample(3, 10))
    assert len(buf.gps) == 11 and buf.gps.rate_hz(9.95, window_s=1.0) == pytest.approx(10.0)
    buf.add_gps(5.0, GpsSample(3, 10))
    assert buf.gps.rejected == 1


def test_motion_is_measured_also_past_the_newest_sample() -> None:
    """A frame newer than the newest sample (a late link) still gets the vehicle's velocity
    and turn rate, from the newest samples: the timing term does not vanish there."""
    buf = PoseBuffer(require_gimbal=False)
    for i in range(20):
        t = i * 0.1
        buf.add_position(t, PositionSample(47.0 + i * 0.1 * 10 / 111_195, 8.0, 50.0, 500.0))
        buf.add_attitude(t, quat_from_euler_deg(30.0 * t, 0.0, 0.0))
        buf.add_gps(t, GpsSample(3, 12))
    for t in (1.0, 1.9, 2.2):  # inside, at the newest sample, 0.3 s past it
        pose = buf.pose_at(t)
        assert pose.velocity_ne[0] == pytest.approx(10.0, rel=0.01)
        assert pose.velocity_ne[1] == pytest.approx(0.0, abs=1e-6)
        assert pose.turn_rate_dps == pytest.approx(30.0, rel=0.01)
