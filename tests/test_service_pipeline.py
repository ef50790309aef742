"""The per-frame core: detections of a planted person become fixes near it and one track."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
from prometheus_client import generate_latest
from structlog.contextvars import merge_contextvars
from structlog.testing import capture_logs

from sard.config import SardConfig, parse_config
from sard.detect.postprocess import Detection
from sard.geo.camera import project
from sard.geo.frames import orientation_from_angles
from sard.health import Metrics
from sard.service.accounting import FrameAccounting
from sard.service.pipeline import CameraPose, DroneAt, FrameProcessor
from sard.track import GroundPoint, ground_distance_m

LAT0, LON0, ALT = 50.2942, 18.6733, 20.0
PERSON_N, PERSON_E = 18.0, 4.0  # metres from the drone


def box_of_person(cfg: SardConfig, pose: CameraPose, north: float, east: float) -> Detection:
    """Project the person's feet and head (1.7 m) and make the box a detector would give."""
    proc = FrameProcessor(cfg)
    ins = proc.intrinsics(cfg.camera.width, cfg.camera.height)
    u, v, ok = project([north, north], [east, east], [ALT, ALT - 1.7], pose.orientation, ins)
    assert ok.all()
    half_w = abs(v[0] - v[1]) * 0.2
    return Detection((u[0] - half_w, v[1], u[0] + half_w, v[0]), 0.8, 0)


def test_planted_person_is_confirmed_near_the_truth() -> None:
    cfg = SardConfig()
    truth_lat, truth_lon, _ = pymap3d.ned2geodetic(PERSON_N, PERSON_E, ALT, LAT0, LON0, ALT)
    truth = GroundPoint(float(truth_lat), float(truth_lon), np.eye(2), 0.0)
    proc = FrameProcessor(cfg)
    confirmed = []
    for frame in range(5):
        yaw = 10.0 * frame  # the drone turns: the box moves across the image
        orient = orientation_from_angles(yaw, gimbal_pitch_deg=-45.0)
        pose = CameraPose(frame * 0.1, LAT0, LON0, ALT, orient, yaw)
        det = box_of_person(cfg, pose, PERSON_N, PERSON_E)
        out = proc.process(
            frame * 0.1, width=cfg.camera.width, height=cfg.camera.height,
            detections=[det], pose=pose,
        )  # fmt: skip
        assert out.fixes is not None
        assert out.fixes.ok.all()
        fix = GroundPoint(float(out.fixes.est_lat[0]), float(out.fixes.est_lon[0]), np.eye(2), 0)
        assert ground_distance_m(fix, truth) < 0.05  # exact geometry: centimetres
        confirmed += out.update.newly_confirmed
    assert len(confirmed) == 1
    track = confirmed[0]
    assert track.fused is not None
    assert ground_distance_m(track.fused, truth) < 0.05
    assert math.isfinite(track.fused.sigma_m)
    assert track.fused.sigma_m > 0


def test_no_pose_means_no_fix_but_tracking_goes_on() -> None:
    proc = FrameProcessor(SardConfig())
    det = Detection((100.0, 100.0, 120.0, 160.0), 0.9, 0)
    out = proc.process(0.0, width=1920, height=1080, detections=[det], pose=None,
                       refusal="pose stale: newest sample 0.8 s old")  # fmt: skip
    assert out.fixes is None
    assert out.refusal == "pose stale: newest sample 0.8 s old"
    assert out.update.track_ids == [1]
    assert proc.tracker.tracks[0].fixes == []


def test_intrinsics_follow_the_frame_size() -> None:
    proc = FrameProcessor(parse_config({"camera": {"width": 1920, "height": 1080}}))
    full, half = proc.intrinsics(1920, 1080), proc.intrinsics(960, 540)
    assert np.allclose(half.fx * 2, full.fx)
    assert np.allclose(half.ppx * 2, full.ppx)


def test_a_person_confirmed_without_a_pose_is_confirmed_in_image_space_and_says_why() -> None:
    """The tracker joins boxes by overlap when there are no fixes (issue 16: 4 confirmations,
    59 fixes `no_pose`): the confirmed track has no position, and the frame says why."""
    proc = FrameProcessor(SardConfig())
    why = "no pose: gimbal: no sample received"
    for i in range(3):
        det = Detection((100.0 + i, 100.0, 120.0 + i, 160.0), 0.9, 0)
        out = proc.process(0.2 * i, width=1920, height=1080, detections=[det], pose=None,
                           refusal=why)  # fmt: skip
    (track,) = out.update.hit
    assert track.confirmed and track.position is None
    assert out.why_no_fix(track.track_id) == why
    # a pose that makes no ground fix (the camera at the horizon): the fix's status says why
    level = CameraPose(t=1.0, lat_deg=50.0, lon_deg=18.0, alt_m=30.0,
                       orientation=orientation_from_angles(0.0, gimbal_pitch_deg=10.0),
                       heading_deg=0.0)  # fmt: skip
    sky = Detection((900.0, 100.0, 940.0, 200.0), 0.9, 0)
    out = proc.process(1.0, width=1920, height=1080, detections=[sky], pose=level)
    assert out.why_no_fix(out.update.track_ids[0]) == "no_intersection"
    assert DroneAt.of_pose(level) is not None and DroneAt.of_pose(None) is None


def test_a_person_scored_below_the_floor_is_held_and_said_once_with_where() -> None:
    """The fixed-mount person at 15 m scored 0.28 (docs/e2e.md): with the floor at 0.3 it was
    never confirmed, and nothing said so. Now: held, logged once with its fix, counted."""
    cfg = parse_config({"track": {"min_median_score": 0.3}})
    proc, accounting = FrameProcessor(cfg), FrameAccounting(Metrics())
    orient = orientation_from_angles(0.0, gimbal_pitch_deg=-45.0)
    pose = CameraPose(0.0, LAT0, LON0, ALT, orient, 0.0)
    det = box_of_person(cfg, pose, PERSON_N, PERSON_E)
    low = Detection(det.box, 0.28, det.class_id)
    with capture_logs(processors=[merge_contextvars]) as logs:
        for frame in range(8):
            out = proc.process(frame * 0.1, width=cfg.camera.width, height=cfg.camera.height,
                               detections=[low], pose=pose)  # fmt: skip
            assert accounting.count(out, proc) == 0  # never a person reported
    (held,) = [e for e in logs if e["event"] == "track_held"]
    assert held["track"] == 1 and held["score"] == 0.28 and held["floor"] == 0.3
    assert held["hits"] == 3 and {"lat", "lon", "sigma_m"} <= set(held)
    exposition = generate_latest(accounting.metrics.registry).decode()
    assert "sard_tracks_held_total 1.0" in exposition
    assert "sard_tracks_confirmed_total 0.0" in exposition
