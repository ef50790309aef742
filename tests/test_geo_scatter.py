"""The scatter alarm: a track's fixes about its fused fix against their own covariances
(`sard.geo.fusion.scatter_test`), flagged in the per-frame core and named in the health."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

import numpy as np
import pymap3d
import pytest
from structlog.testing import capture_logs
from test_service_pipeline import box_of_person

from sard.camera.reader import Frame
from sard.config import SardConfig
from sard.detect.detector import DetectResult
from sard.detect.postprocess import Detection
from sard.detect.tiling import TilePlan
from sard.geo.frames import orientation_from_angles
from sard.geo.fusion import SCATTER_MIN_RATIO, chi2_quantile, scatter_test
from sard.service.daemon import Service
from sard.service.health import SCATTER_HINT, daemon_health
from sard.service.pipeline import CameraPose, Detected, FrameProcessor
from sitl.autopilot import wait_for

LAT0, LON0 = 50.2942, 18.6733


def _latlon(north: np.ndarray, east: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lat, lon, _ = pymap3d.ned2geodetic(north, east, 0.0, LAT0, LON0, 0.0)
    return np.asarray(lat), np.asarray(lon)


@pytest.mark.parametrize("dof", [4, 8, 40, 398])
def test_chi2_quantile_matches_the_tables(dof: int) -> None:
    table = {4: 18.467, 8: 26.124, 40: 73.402, 398: 490.913}  # χ² 99.9 % (scipy.stats)
    assert chi2_quantile(dof) == pytest.approx(table[dof], rel=0.015)


def test_fixes_that_scatter_as_they_say_are_not_flagged() -> None:
    rng = np.random.default_rng(5)
    flagged, ratios = 0, []
    for _ in range(300):
        n = int(rng.integers(5, 60))
        sigma = rng.uniform(0.2, 3.0, n)
        north, east = rng.normal(0, sigma), rng.normal(0, sigma)
        cov = np.eye(2) * (sigma**2)[:, None, None]
        lat, lon = _latlon(north, east)
        w = 1 / sigma**2  # about the inverse-variance mean, as fusion puts the fused fix
        c_lat, c_lon = _latlon(np.sum(w * north) / w.sum(), np.sum(w * east) / w.sum())
        s = scatter_test(lat, lon, cov, float(c_lat), float(c_lon))
        flagged += s.disagree
        ratios.append(s.ratio)
    assert flagged == 0
    assert np.median(ratios) == pytest.approx(1.0, abs=0.15)


def test_a_ring_of_fixes_is_flagged_once_the_shared_gps_term_is_set_aside() -> None:
    # A heading offset draws the fixes of a circling drone on a ring around the person.
    angle = np.radians(np.arange(0, 360, 20.0))
    north, east = 2.5 * np.cos(angle), 2.5 * np.sin(angle)
    cov = np.eye(2) * (1.5**2 + 0.4**2)  # GPS 1.5 m (shared by the fixes) + 0.4 m of their own
    lat, lon = _latlon(north, east)
    centre = (LAT0, LON0)
    plain = scatter_test(lat, lon, np.broadcast_to(cov, (len(angle), 2, 2)), *centre)
    assert not plain.disagree  # the GPS term would hide the ring
    own = scatter_test(lat, lon, np.broadcast_to(cov, (len(angle), 2, 2)), *centre,
                       common_sigma_m=1.5)  # fmt: skip
    assert own.disagree and own.ratio > SCATTER_MIN_RATIO
    few = scatter_test(lat[:4], lon[:4], np.broadcast_to(cov, (4, 2, 2)), *centre,
                       common_sigma_m=1.5)  # fmt: skip
    assert not few.disagree  # four fixes: never flagged


def _orbit_frames(heading_offset_deg: float) -> list[tuple[CameraPose, CameraPose, Detection]]:
    """A drone circling a standing person, its compass off by ``heading_offset_deg``: per
    frame the true pose, the pose the drone reports, and the person's box."""
    cfg = SardConfig()
    frames = []
    for k in range(12):
        bearing = 30.0 * k  # of the drone from the person
        n0, e0 = 18.0 * np.cos(np.radians(bearing)), 18.0 * np.sin(np.radians(bearing))
        lat, lon = (float(x[0]) for x in _latlon(np.array([n0]), np.array([e0])))
        yaw = (bearing + 180.0) % 360
        true = CameraPose(k * 0.5, lat, lon, 20.0,
                          orientation_from_angles(yaw, gimbal_pitch_deg=-48.0), yaw)  # fmt: skip
        told = CameraPose(k * 0.5, lat, lon, 20.0, orientation_from_angles(
            yaw + heading_offset_deg, gimbal_pitch_deg=-48.0), yaw)  # fmt: skip
        frames.append((true, told, box_of_person(cfg, true, -n0, -e0)))
    return frames


def _orbit(heading_offset_deg: float) -> tuple[FrameProcessor, list[int]]:
    cfg = SardConfig()
    proc = FrameProcessor(cfg)
    flagged = []
    for _true, told, det in _orbit_frames(heading_offset_deg):
        out = proc.process(told.t, width=cfg.camera.width, height=cfg.camera.height,
                           detections=[det], pose=told)  # fmt: skip
        flagged += [t.track_id for t in out.newly_disagreeing]
    return proc, flagged


def test_the_core_flags_a_planted_heading_offset_once_and_the_health_names_it() -> None:
    proc, flagged = _orbit(15.0)
    (track,) = proc.confirmed.values()
    assert flagged == [track.track_id]  # once, when it began
    assert set(proc.disagreeing) == {track.track_id}
    report = daemon_health(model="m", slow=None, camera=None, link=None, staleness_s=1.0,
                           disagreeing=proc.disagreeing)  # fmt: skip
    (geo,) = [c for c in report.checks if c.name == "geo"]
    assert geo.level == "degraded" and SCATTER_HINT in geo.reason
    assert f"track {track.track_id}" in geo.reason
    clean, none = _orbit(0.0)
    assert none == [] and clean.disagreeing == {} and len(clean.confirmed) == 1
    healthy = daemon_health(model="m", slow=None, camera=None, link=None, staleness_s=1.0,
                            disagreeing=clean.disagreeing)  # fmt: skip
    assert [c.name for c in healthy.checks] == ["model"]


async def test_the_daemon_counts_logs_and_reports_disagreeing_fixes() -> None:
    """The daemon's tracking stage on the planted-offset orbit: the counter in /metrics, one
    warning line, and the health's geo check (the frames go in through its own inbox)."""
    cfg = SardConfig()
    service = Service(cfg)
    processor = FrameProcessor(cfg)
    service.processor = processor
    inbox: asyncio.Queue[Any] = asyncio.Queue()
    for k, (_true, told, det) in enumerate(_orbit_frames(15.0)):
        image = np.zeros((cfg.camera.height, cfg.camera.width, 3), np.uint8)
        frame = Frame(image, k + 1, told.t, "test")
        found = DetectResult([det], TilePlan((), True, 1, 1, "off"), 0.0, 0.0)
        inbox.put_nowait(Detected(frame, told, None, None, found))
    with capture_logs() as logs:
        task = asyncio.create_task(service._track(processor, inbox, asyncio.Queue(), None))
        await wait_for(lambda: service.metrics.value("sard_frames_processed_total") == 12, 10,
                       "the twelve frames tracked")  # fmt: skip
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    assert service.metrics.value("sard_tracks_disagreeing_total") == 1
    (line,) = [e for e in logs if e["event"] == "track_fixes_disagree"]
    assert line["hint"] == SCATTER_HINT and line["chi2_per_dof"] > SCATTER_MIN_RATIO
    (geo,) = [c for c in service.health().checks if c.name == "geo"]
    assert geo.level == "degraded" and SCATTER_HINT in geo.reason
