"""Self-calibration in flight (`sard.service.selfcal`): a planted gimbal-pitch and heading bias
in the poses of a drone circling a standing person is fitted within its standard errors, and
applied only with ``apply``, only when the standard errors are small, never from a refused fit."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from structlog.testing import capture_logs

from sard.camera.reader import Frame
from sard.config import SardConfig, parse_config
from sard.detect.detector import DetectResult
from sard.detect.postprocess import Detection
from sard.detect.tiling import TilePlan
from sard.geo.camera import project
from sard.geo.frames import euler_matrix, matrix_quaternion, orientation_from_angles
from sard.geo.observations import Calibration
from sard.geo.stationary import earth_angles
from sard.service.daemon import Service
from sard.service.health import self_calibration_health
from sard.service.pipeline import CameraPose, Detected, FrameProcessor
from sard.service.poses import camera_pose
from sard.service.selfcal import SelfCalibration
from sard.telemetry.buffer import Pose
from sitl.autopilot import wait_for

LAT0, LON0 = 50.2942, 18.6733


def _config(**geo: Any) -> SardConfig:
    return parse_config({"geo": geo})


def _orbit(
    *,
    pitch_bias: float,
    heading_bias: float,
    alt: float = 20.0,
    radius: float = 18.0,
    frames: int = 24,
    arc_deg: float = 360.0,
    noise_px: float = 0.5,
    seed: int = 0,
) -> list[tuple[CameraPose, Detection]]:
    """The drone circles a person at the origin looking at it; its gimbal pitch and heading
    read low by the planted biases (`Calibration`: bias + reported = true). Per frame the pose
    it reports and the person's box (from the true pose, with pixel noise)."""
    cfg = SardConfig()
    ins = FrameProcessor(cfg).intrinsics(cfg.camera.width, cfg.camera.height)
    rng = np.random.default_rng(seed)
    pitch = -float(np.degrees(np.arctan2(alt, radius)))
    out = []
    for k in range(frames):
        bearing = arc_deg * k / frames  # of the drone from the person
        n0, e0 = radius * np.cos(np.radians(bearing)), radius * np.sin(np.radians(bearing))
        lat, lon, _ = pymap3d.ned2geodetic(n0, e0, 0.0, LAT0, LON0, 0.0)
        yaw = (bearing + 180.0) % 360
        true = orientation_from_angles(yaw, gimbal_pitch_deg=pitch)
        told = orientation_from_angles(yaw - heading_bias, gimbal_pitch_deg=pitch - pitch_bias)
        u, v, ok = project([-n0, -n0], [-e0, -e0], [alt, alt - 1.7], true, ins)
        assert ok.all()
        u0, v0 = u + rng.normal(0, noise_px, 2), v + rng.normal(0, noise_px, 2)
        half_w = abs(v0[0] - v0[1]) * 0.2
        box = (u0[0] - half_w, v0[1], u0[0] + half_w, v0[0])
        pose = CameraPose(k * 0.5, float(lat), float(lon), alt, told, yaw - heading_bias)
        out.append((pose, Detection(box, 0.8, 0)))
    return out


def _collect(cfg: SardConfig, frames: list[tuple[CameraPose, Detection]]) -> SelfCalibration:
    proc = FrameProcessor(cfg)
    cal = SelfCalibration(cfg, Service(cfg).metrics)
    w, h = cfg.camera.width, cfg.camera.height
    for pose, det in frames:
        out = proc.process(pose.t, width=w, height=h, detections=[det], pose=pose)
        cal.add(out, proc, w, h)
    return cal


@settings(max_examples=12, deadline=None)
@given(
    pitch_bias=st.floats(-4.0, 4.0),
    heading_bias=st.floats(-6.0, 6.0),
    alt=st.floats(15.0, 40.0),
    radius=st.floats(12.0, 40.0),
    seed=st.integers(0, 2**16),
)
def test_planted_biases_are_fitted_within_three_standard_errors(
    pitch_bias: float, heading_bias: float, alt: float, radius: float, seed: int
) -> None:
    cfg = _config(self_calibration="report")
    cal = _collect(cfg, _orbit(pitch_bias=pitch_bias, heading_bias=heading_bias, alt=alt,
                               radius=radius, seed=seed))  # fmt: skip
    result = cal.job()()
    assert result is not None and "refused" not in result, result
    fitted, se = result["fitted"], result["stderr"]
    for name, planted in (
        ("gimbal_pitch_bias_deg", pitch_bias),
        ("heading_bias_deg", heading_bias),
    ):
        assert abs(fitted[name] - planted) <= 3 * se[name] + 0.02, (name, fitted, se)
    assert cal.settle(result) is None  # report: never applied
    assert not cal.applied and cal.in_effect == cal.configured


def test_apply_takes_a_fit_with_small_errors_once_and_report_never() -> None:
    frames = _orbit(pitch_bias=5.0, heading_bias=-4.0)
    cal = _collect(_config(self_calibration="apply"), frames)
    with capture_logs() as logs:
        chosen = cal.settle(cal.job()())
        again = cal.settle(cal.job()())
    assert chosen is not None and cal.applied
    assert chosen.gimbal_pitch_bias_deg == pytest.approx(5.0, abs=0.2)
    assert chosen.heading_bias_deg == pytest.approx(-4.0, abs=0.3)
    assert again is None  # once
    assert [e["event"] for e in logs].count("self_calibration_applied") == 1
    assert [e["event"] for e in logs].count("self_calibration_fitted") == 2
    status = cal.status()
    assert status is not None and status.in_effect == chosen
    report = _collect(_config(self_calibration="report"), frames)
    assert report.settle(report.job()()) is None and not report.applied


def test_apply_refuses_a_fit_whose_errors_are_not_small() -> None:
    # an 11° arc of noisy boxes: a kept fit (errors under sard.geo.selfcal's 2°), not a tight one
    cal = _collect(_config(self_calibration="apply", self_calibration_min_heading_span_deg=10),
                   _orbit(pitch_bias=5.0, heading_bias=-4.0, arc_deg=11.0, frames=12,
                          noise_px=4.0))  # fmt: skip
    result = cal.job()()
    assert result is not None and "refused" not in result
    assert max(result["stderr"].values()) > 1.0
    assert cal.settle(result) is None and not cal.applied
    assert cal.not_applied is not None
    assert cal.not_applied.startswith("standard error above 1°: heading ± ")


def test_apply_never_moves_a_bias_beyond_the_bound() -> None:
    cal = _collect(_config(self_calibration="apply", self_calibration_max_correction_deg=2.0),
                   _orbit(pitch_bias=5.0, heading_bias=-1.0))  # fmt: skip
    assert cal.settle(cal.job()()) is None and not cal.applied
    assert cal.not_applied == "correction beyond ±2°: gimbal pitch +5.0°"
    status = cal.status()
    assert status is not None
    check = self_calibration_health(status)
    assert check.level == "degraded" and check.reason.endswith(f"; not applied: {cal.not_applied}")


def test_a_refused_fit_is_never_applied() -> None:
    # an 11° arc of very noisy boxes: the span setting is met, the geometry too poor
    cal = _collect(_config(self_calibration="apply", self_calibration_min_heading_span_deg=10),
                   _orbit(pitch_bias=5.0, heading_bias=-4.0, arc_deg=11.0, frames=12,
                          noise_px=8.0))  # fmt: skip
    result = cal.job()()
    assert result is not None and "refused" in result
    assert cal.settle(result) is None and not cal.applied


def test_too_few_headings_feed_no_fit() -> None:
    cal = _collect(_config(self_calibration="apply"),
                   _orbit(pitch_bias=5.0, heading_bias=-4.0, arc_deg=60.0))  # fmt: skip
    assert cal.job()() is None


@settings(max_examples=40, deadline=None)
@given(
    yaw=st.floats(-180, 180),
    pitch=st.floats(-120, 10),
    roll=st.floats(-20, 20),
    h=st.floats(-15, 15),
    p=st.floats(-15, 15),
)
def test_earth_angles_take_the_biases_out(
    yaw: float, pitch: float, roll: float, h: float, p: float
) -> None:
    raw = orientation_from_angles(yaw, gimbal_pitch_deg=pitch, gimbal_roll_deg=roll)
    y, q, r = earth_angles(raw.with_bias(heading_deg=h, pitch_deg=p), Calibration(p, h))
    back = orientation_from_angles(y, gimbal_pitch_deg=q, gimbal_roll_deg=r)
    np.testing.assert_allclose(back.matrix, raw.matrix, atol=1e-9)
    nadir = orientation_from_angles(yaw, gimbal_pitch_deg=-90.0)
    y, q, r = earth_angles(nadir, Calibration())
    back = orientation_from_angles(y, gimbal_pitch_deg=q, gimbal_roll_deg=r)
    np.testing.assert_allclose(back.matrix, nadir.matrix, atol=1e-9)


async def _drive(mode: str) -> tuple[Service, FrameProcessor, list[Any]]:
    """The daemon's tracking stage and its self-calibration task on the biased orbit (the
    frames go in through the stage's own inbox) until a fit was taken."""
    cfg = _config(self_calibration=mode, self_calibration_interval_s=0.1)
    service = Service(cfg)
    processor = FrameProcessor(cfg)
    service.processor = processor
    inbox: asyncio.Queue[Any] = asyncio.Queue()
    for k, (pose, det) in enumerate(_orbit(pitch_bias=5.0, heading_bias=-4.0)):
        image = np.zeros((cfg.camera.height, cfg.camera.width, 3), np.uint8)
        found = DetectResult([det], TilePlan((), True, 1, 1, "off"), 0.0, 0.0)
        inbox.put_nowait(Detected(Frame(image, k + 1, pose.t, "test"), pose, None, None, found))
    with capture_logs() as logs:
        tasks = [
            asyncio.create_task(service._track(processor, inbox, asyncio.Queue(), None)),
            asyncio.create_task(service.selfcal.run(processor)),
        ]
        await wait_for(lambda: service.metrics.value("sard_frames_processed_total") == 24, 10,
                       "the orbit tracked")  # fmt: skip
        await wait_for(lambda: (service.selfcal.fit or {}).get("n") == 24, 20,
                       "a fit of the whole orbit")  # fmt: skip
        for task in tasks:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
    return service, processor, logs


async def test_the_daemon_reports_the_biases_and_degrades_its_health() -> None:
    service, processor, logs = await _drive("report")
    assert processor.geolocator.calibration == Calibration()  # reported, not applied
    assert any(e["event"] == "self_calibration_fitted" for e in logs)
    assert not any(e["event"] == "self_calibration_applied" for e in logs)
    pitch = service.metrics.value("sard_self_calibration_bias_degrees", parameter="gimbal_pitch")
    assert pitch == pytest.approx(5.0, abs=0.2)
    assert service.metrics.value("sard_self_calibration_applied") == 0
    (check,) = [c for c in service.health().checks if c.name == "self_calibration"]
    assert check.level == "degraded"
    assert check.reason.startswith("biases large: gimbal pitch +5.0 ± ")


async def test_the_daemon_applies_a_tight_fit_to_its_geolocator() -> None:
    service, processor, logs = await _drive("apply")
    cal = processor.geolocator.calibration  # the first tight fit (maybe of part of the orbit)
    assert cal.gimbal_pitch_bias_deg == pytest.approx(5.0, abs=0.5)
    assert cal.heading_bias_deg == pytest.approx(-4.0, abs=0.5)
    assert cal == service.selfcal.in_effect and cal.alt_scale == 1.0
    assert [e["event"] for e in logs].count("self_calibration_applied") == 1
    assert service.metrics.value("sard_self_calibration_applied") == 1
    (check,) = [c for c in service.health().checks if c.name == "self_calibration"]
    assert check.level == "ok" and check.reason.endswith("(applied)")
    assert "gimbal pitch +5.0 ± " in check.reason


def test_off_collects_nothing_and_has_no_health_check() -> None:
    cal = _collect(SardConfig(), _orbit(pitch_bias=5.0, heading_bias=-4.0))
    assert len(cal.rows) == 0 and cal.status() is None
    names = [c.name for c in Service(SardConfig()).health().checks]
    assert "self_calibration" not in names


def test_a_recalibrated_processor_builds_poses_whose_biases_come_out_again() -> None:
    """What `apply` changes for the next frames: `_detect` builds each pose with the processor's
    geolocator, so the pose carries the applied biases, and the rows take them out again."""
    proc = FrameProcessor(SardConfig())
    gimbal_q = tuple(matrix_quaternion(euler_matrix(30.0, -50.0, 0.0))[0].tolist())
    tele = Pose(1.0, LAT0, LON0, 20.0, 300.0, (1.0, 0.0, 0.0, 0.0), 30.0, 0.0, 0.0, gimbal_q,
                30.0, -50.0, 0.0, 3, 12, 0.0)  # fmt: skip
    before = camera_pose(tele, proc.geolocator)
    proc.recalibrate(Calibration(4.0, -3.0))
    after = camera_pose(tele, proc.geolocator)
    assert after.calibration == Calibration(4.0, -3.0) and before.calibration == Calibration()
    assert after.orientation.heading_deg[0] == pytest.approx(27.0)
    assert after.orientation.pitch_deg[0] == pytest.approx(-46.0)
    for pose in (before, after):
        assert earth_angles(pose.orientation, pose.calibration) == pytest.approx((30.0, -50.0, 0.0))
