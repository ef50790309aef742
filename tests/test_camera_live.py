"""The MAVLink camera protocol live: the fake autopilot's camera component (100) over real
MAVLink/UDP, read by a `TelemetryHub` (`sard.telemetry.camera_link`). A zoom mid-flight changes
the field of view the frame processor uses for frames after it (not before); a camera that
disagrees with the configuration warns once; ``camera.source = "mavlink"`` resolves to the URI
the camera announces."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

import numpy as np
import pymap3d
import pytest
from link_support import connected_hub
from pymavlink.dialects.v20 import ardupilotmega as mav2
from structlog.testing import capture_logs

from sard.camera import make_source
from sard.camera.announced import NOT_ANNOUNCED
from sard.camera.source import CameraUnavailable
from sard.config import SardConfig
from sard.config.camera import CameraConfig
from sard.geo.engine import Geolocator
from sard.health import Check
from sard.service.centre import CentreCrossCheck, sard_centre
from sard.service.health import geometry_health, warn_on_check
from sard.service.pipeline import FrameProcessor
from sard.service.poses import camera_pose
from sard.telemetry import PoseUnavailable, TelemetryHub
from sard.telemetry.camera_proto import CameraGeometry
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.autopilot.camera import CameraSpec
from sitl.scenario import Flight, Scenario
from sitl.scene.camera import SceneCamera, camera_axes

HOVER = Scenario(name="hover", arm_at_s=0.0, flight=Flight(altitude_m=30.0, climb_rate_m_s=20.0))
"""At 30 m after 1.5 s, camera 45° down."""


def _announced(g: CameraGeometry, hfov: float) -> bool:
    """The camera has announced ``hfov`` by now."""
    fov = g.fov_at(time.monotonic())
    return fov is not None and abs(fov[0] - hfov) < 0.01


def _fake(camera: CameraSpec) -> FakeAutopilot:
    url = f"udpout://127.0.0.1:{free_udp_port()}"
    return FakeAutopilot(url, scenario=HOVER, camera=camera)


async def test_a_mid_flight_zoom_changes_the_hfov_sard_uses() -> None:
    processor = FrameProcessor(SardConfig())
    base = float(processor.geolocator.intrinsics.hfov_deg[0])
    with _fake(CameraSpec()) as fake:
        async with connected_hub(fake) as hub:
            g = hub.camera.geometry
            await wait_for(lambda: g.fov.count > 0 and g.info is not None, 10.0, "the camera")
            before = time.monotonic()
            assert abs(g.zoom_at(before, base) - 1.0) < 1e-6  # float32 on the wire
            fake.set_zoom(4.0)
            narrow = fake.camera_hfov_deg
            assert narrow is not None and narrow < 25.0
            await wait_for(lambda: _announced(g, narrow), 10.0, "the zoom")
            after = time.monotonic()
            used = processor.intrinsics(1920, 1080, g.zoom_at(after, base)).hfov_deg
            assert abs(float(used[0]) - narrow) < 0.01
            wide = processor.intrinsics(1280, 720, g.zoom_at(before, base)).hfov_deg
            assert abs(float(wide[0]) - 76.0) < 0.01  # a frame from before the zoom: wide


async def test_a_camera_streaming_nothing_is_asked_for_everything() -> None:
    with _fake(CameraSpec(stream_hz=0.0)) as fake:
        async with connected_hub(fake) as hub:
            g = hub.camera.geometry
            await wait_for(
                lambda: g.fov.count > 0 and g.info is not None and g.stream is not None,
                10.0,
                "the camera's answers",
            )
            asked = set(fake.camera_requests)
            assert {
                mav2.MAVLINK_MSG_ID_CAMERA_INFORMATION,
                mav2.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION,
                mav2.MAVLINK_MSG_ID_CAMERA_FOV_STATUS,
            } <= asked
            fake.set_zoom(2.0)  # not streamed: the stale FOV is asked for again
            narrow = fake.camera_hfov_deg
            assert narrow is not None
            await wait_for(lambda: _announced(g, narrow), 10.0, "the zoom")


async def test_configured_and_announced_geometry_disagreeing_warns_once() -> None:
    cfg = CameraConfig()  # 76°, 1920×1080
    calls = 0
    with _fake(CameraSpec(wide_hfov_deg=60.0, width=1280, height=720)) as fake:
        async with connected_hub(fake) as hub:

            def check() -> object:
                nonlocal calls
                calls += 1
                return geometry_health(hub.camera.geometry, cfg)

            with capture_logs() as logs:
                task = asyncio.create_task(
                    warn_on_check(check, "camera_geometry_mismatch", every_s=0.02)  # type: ignore[arg-type]
                )
                try:
                    await wait_for(lambda: hub.camera.geometry.stream is not None, 10.0, "stream")
                    await wait_for(lambda: any(e["event"] == "camera_geometry_mismatch"
                                               for e in logs), 5.0, "the warning")  # fmt: skip
                    seen = calls
                    await wait_for(lambda: calls >= seen + 10, 5.0, "ten more checks")
                finally:
                    task.cancel()
    warned = [e for e in logs if e["event"] == "camera_geometry_mismatch"]
    assert len(warned) == 1
    assert "hfov 76.0° configured, 60.0° announced" in warned[0]["reason"]
    assert "resolution 1920×1080 configured, 1280×720 announced" in warned[0]["reason"]
    health = geometry_health(hub.camera.geometry, cfg)
    assert health is not None and health.level == "degraded"


async def test_camera_source_mavlink_resolves_to_the_announced_uri() -> None:
    uri = "rtsp://127.0.0.1:8554/zoomcam"
    announced: list[str | None] = [None]
    source = make_source(CameraConfig(source="mavlink"), announced=lambda: announced[0])
    assert source.kind == "mavlink"
    with pytest.raises(CameraUnavailable, match="no stream announced yet"):
        source.open()  # nothing announced: the reader's health names why
    assert NOT_ANNOUNCED.startswith('camera.source = "mavlink"')
    with _fake(CameraSpec(uri=uri)) as fake:
        async with connected_hub(fake) as hub:
            g = hub.camera.geometry
            await wait_for(lambda: g.stream_uri is not None, 10.0, "the announced stream")
            announced[0] = g.stream_uri
    assert announced[0] == uri
    assert source.description == f"mavlink ({uri})"


def _ground_truth(fake: FakeAutopilot, t: float, u: float, v: float) -> tuple[float, float]:
    """Where pixel (u, v) of the fake's camera, zoomed as it is now, meets the ground at ``t``:
    the scene camera's own pinhole (`sitl.scene.camera`), not sard's."""
    pose = fake.true_pose(t)
    hfov = fake.camera_hfov_deg
    assert hfov is not None
    cam = SceneCamera(1920, 1080, hfov, 2 * math.degrees(math.atan(
        math.tan(math.radians(hfov) / 2) * 1080 / 1920)))  # fmt: skip
    o = fake.scenario.origin
    n, e, d = pymap3d.geodetic2ned(
        pose.lat_deg, pose.lon_deg, pose.alt_amsl_m, o.lat_deg, o.lon_deg, o.alt_amsl_m
    )
    axes = camera_axes(pose.gimbal_yaw_deg, pose.gimbal_pitch_deg, pose.gimbal_roll_deg)
    ray = axes.T @ np.array([(u - 960) / cam.fx, (v - 540) / cam.fy, 1.0])
    s = -float(d) / ray[2]
    lat, lon, _ = pymap3d.ned2geodetic(
        float(n) + s * ray[0], float(e) + s * ray[1], 0.0, o.lat_deg, o.lon_deg, o.alt_amsl_m
    )
    return float(lat), float(lon)


async def test_a_fix_on_a_zoomed_camera_lands_right() -> None:
    """Known truth: at 3× (hfov 28.5°) a pixel off centre is located within 0.5 m of where
    the scene camera says it looks; taking the wide geometry instead errs by metres."""
    processor = FrameProcessor(SardConfig())
    base = float(processor.geolocator.intrinsics.hfov_deg[0])
    u, v = 1700.0, 900.0
    with _fake(CameraSpec()) as fake:
        async with connected_hub(fake) as hub:
            g = hub.camera.geometry
            await wait_for(lambda: fake.true_pose().alt_rel_m >= 30.0, 5.0, "hovering at 30 m")
            fake.set_zoom(3.0)
            narrow = fake.camera_hfov_deg
            assert narrow is not None
            await wait_for(lambda: _announced(g, narrow), 10.0, "the zoom")
            t = time.monotonic()  # the zoom is announced by now
            await wait_for(lambda: hub.pose_at(t).age_s < 0.05, 5.0, "a pose after the zoom",
                           retry_on=(PoseUnavailable,))  # fmt: skip
            truth = _ground_truth(fake, t, u, v)
            errors = {}
            for name, zoom in (("announced", g.zoom_at(t, base)), ("wide", 1.0)):
                geolocator = processor.at_size(1920, 1080, zoom)
                cp = camera_pose(hub.pose_at(t), geolocator)
                fix = geolocator.fix_pixels(
                    cp.lat_deg, cp.lon_deg, cp.alt_m, u, v, orientation=cp.orientation
                )
                assert bool(fix.ok[0])
                n, e, _ = pymap3d.geodetic2ned(
                    float(fix.est_lat[0]), float(fix.est_lon[0]), 0.0, truth[0], truth[1], 0.0
                )
                errors[name] = math.hypot(float(n), float(e))
    assert errors["announced"] < 0.5, errors
    assert errors["wide"] > 10.0, errors


async def test_sards_image_centre_beside_the_cameras_own_and_a_heading_error_shows() -> None:
    """``camera.centre_check_m``: the fake camera puts its optical axis on flat ground from the
    true gimbal (its own geometry: `sitl.autopilot.camera.centre_on_ground`), sard from the
    telemetry and ``[camera]`` with the geolocation every fix uses. Right: a metre apart. With
    a 20° heading bias configured, ~10 m apart at 30 m range: the ``centre`` check degrades."""
    right = FrameProcessor(SardConfig()).geolocator
    biased = SardConfig.model_validate({"camera": {"heading_bias_deg": 20.0}})
    wrong = FrameProcessor(biased).geolocator
    with _fake(CameraSpec(stream_hz=4.0)) as fake:
        async with connected_hub(fake) as hub:
            g = hub.camera.geometry

            def hovering() -> bool:
                got = g.centre
                position = hub.latest_position()
                return got is not None and position is not None and position.alt_rel_m > 29.9

            await wait_for(hovering, 10.0, "the camera's centre at 30 m")
            await wait_for(
                lambda: g.centre is not None and sard_centre(hub, right, g.centre) is not None,
                5.0, "sard's centre of the same time",
            )  # fmt: skip
            assert g.centre is not None
            at = g.centre[0]
            ok, off = sard_centre(hub, right, g.centre), sard_centre(hub, wrong, g.centre)
            height = hub.pose_at(at).alt_rel_m
            assert ok is not None and off is not None
            assert abs(ok.range_m - height) < 0.5 and ok.distance_m < 1.0, (ok, height)  # 45° down
            bias = 2 * height * math.sin(math.radians(10.0))  # a 20° turn about the vehicle
            assert abs(off.distance_m - bias) < 1.0, (off, bias)
            right_check = await _compared(CentreCrossCheck(5.0), hub, right)
            wrong_check = await _compared(CentreCrossCheck(5.0), hub, wrong)
    assert right_check is not None and right_check.level == "ok", right_check
    assert wrong_check is not None and wrong_check.level == "degraded", wrong_check
    assert "check camera.mount, the gimbal frame and the heading" in wrong_check.reason
    assert CentreCrossCheck(0.0).check() is None  # off by default


async def _compared(
    check: CentreCrossCheck, hub: TelemetryHub, geolocator: Geolocator
) -> Check | None:
    """``check`` run until it has compared one camera centre; its health check then."""
    task = asyncio.create_task(check.run(hub, lambda: geolocator))
    try:
        await wait_for(lambda: check.check() is not None, 5.0, "a comparison")
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    return check.check()
