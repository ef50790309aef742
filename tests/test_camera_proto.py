"""The MAVLink camera protocol's parsers and `CameraGeometry` (`sard.telemetry.camera_proto`):
bounded values, the step series of the FOV, the zoom factor and the configured-vs-announced
rule (`sard.service.health.geometry_health`), without a link."""

from __future__ import annotations

import json
import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from sard.config.camera import CameraConfig
from sard.geo.intrinsics import Intrinsics
from sard.service.health import geometry_health
from sard.telemetry.camera_link import CameraLink
from sard.telemetry.camera_proto import (
    INT32_MAX,
    CameraGeometry,
    camera_fov_status,
    video_stream_information,
    zoom_factor,
    zoomed_hfov_deg,
)
from sard.telemetry.raw import Raw, Stamper

CAM = (1, 100)


def _raw(message: str, source: tuple[int, int] = CAM, **fields: object) -> Raw:
    return Raw(message, source, dict(fields))


def _fov(hfov: float, vfov: float = 40.0, **extra: object) -> Raw:
    fields: dict[str, object] = {"time_boot_ms": 1000, "lat_image": INT32_MAX}
    fields.update({"lon_image": INT32_MAX, "hfov": hfov, "vfov": vfov, **extra})
    return Raw("CAMERA_FOV_STATUS", CAM, fields)


STREAM = _raw(
    "VIDEO_STREAM_INFORMATION", stream_id=1, resolution_h=1920, resolution_v=1080, hfov=76,
    uri="rtsp://127.0.0.1:8554/sard", name="main",
)  # fmt: skip


@given(base=st.floats(5.0, 170.0), hfov=st.floats(0.5, 170.0), width=st.integers(64, 8192))
def test_the_zoom_factor_gives_the_announced_fov_at_any_width(
    base: float, hfov: float, width: int
) -> None:
    """Focal lengths × `zoom_factor(base, hfov)` turn a camera of ``base`` into one of ``hfov``:
    what `FrameProcessor.at_size` does with it, for any image width."""
    ins = Intrinsics.from_fov(width, width * 9 // 16 or 1, base, 40.0)
    zoomed = ins.fx * zoom_factor(base, hfov)
    got = math.degrees(2 * math.atan((width / 2) / float(zoomed[0])))
    assert math.isclose(got, hfov, rel_tol=1e-9, abs_tol=1e-9)
    assert math.isclose(zoomed_hfov_deg(base, zoom_factor(base, hfov)), hfov, abs_tol=1e-9)


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_a_fov_outside_0_to_180_is_not_believed(hfov: float) -> None:
    fov = camera_fov_status(_fov(hfov))
    assert (fov is not None) == (math.isfinite(hfov) and 0 < hfov < 180)


def test_the_image_centre_is_read_and_unknown_stays_unknown() -> None:
    known = camera_fov_status(_fov(30.0, lat_image=502_942_490, lon_image=186_733_230))
    assert known is not None and known.centre == (50.294249, 18.673323)
    unknown = camera_fov_status(_fov(30.0))
    assert unknown is not None and unknown.centre is None


@given(st.text(max_size=200))
def test_a_stream_uri_is_bounded_printable_rtsp(uri: str) -> None:
    stream = video_stream_information(_raw("VIDEO_STREAM_INFORMATION", uri=uri))
    text = uri.split("\0", maxsplit=1)[0]
    printable = len(text) <= 160 and all(" " <= c <= "~" for c in text)
    assert (stream is not None) == printable
    if stream is not None and stream.uri:
        assert stream.uri.lower().startswith(("rtsp://", "rtsps://")) and len(stream.uri) <= 160


def test_a_uri_as_mavlink_bytes_is_cut_at_the_nul() -> None:
    raw = list(b"rtsp://10.0.0.2/live") + [0] * 140
    stream = video_stream_information(_raw("VIDEO_STREAM_INFORMATION", uri=raw))
    assert stream is not None and stream.uri == "rtsp://10.0.0.2/live"
    assert video_stream_information(_raw("VIDEO_STREAM_INFORMATION", uri="http://x/")).uri == ""  # type: ignore[union-attr]


def test_the_fov_is_a_step_series_looked_up_at_the_frame_time() -> None:
    g = CameraGeometry(60.0)
    g.take(STREAM, 0.0)
    g.take(_fov(76.0), 10.0)
    g.take(_fov(20.0), 20.0)
    assert g.fov_at(5.0) is None and g.zoom_at(5.0, 76.0) == 1.0  # before any: as configured
    assert g.zoom_at(15.0, 76.0) == 1.0
    assert math.isclose(g.zoom_at(20.0, 76.0), zoom_factor(76.0, 20.0))
    assert math.isclose(g.zoom_at(25.0, 76.0), zoom_factor(76.0, 20.0))


def test_the_zoom_is_relative_to_the_cameras_own_widest() -> None:
    """A configured (calibrated) 74° is kept at the wide end: the factor is the announced FOV
    relative to the camera's announced 76°, not the configured 74°."""
    g = CameraGeometry(60.0)
    g.take(STREAM, 0.0)
    g.take(_fov(76.0), 1.0)
    assert g.zoom_at(1.0, 74.0) == 1.0
    without_wide = CameraGeometry(60.0)
    without_wide.take(_fov(40.0), 1.0)
    assert math.isclose(without_wide.zoom_at(1.0, 74.0), zoom_factor(74.0, 40.0))


def test_the_first_camera_heard_is_locked_in() -> None:
    g = CameraGeometry(60.0)
    g.take(_fov(50.0), 1.0)
    assert (
        g.take(
            _fov(
                10.0,
            ),
            2.0,
        )
        is not None
    )
    assert g.take(Raw("CAMERA_FOV_STATUS", (1, 101), {"hfov": 5.0}), 3.0) is None
    assert g.component == CAM and g.ignored == 1 and g.fov_at(3.0) == (10.0, 40.0)


def test_a_new_zoom_level_asks_for_the_fov_at_once() -> None:
    link = CameraLink(CameraGeometry(60.0), Stamper("arrival"), lambda: 100.0)
    for name, fields in (
        ("CAMERA_INFORMATION", {"focal_length": 4.0, "sensor_size_h": 6.17, "resolution_h": 1920}),
        ("VIDEO_STREAM_INFORMATION", {"uri": "rtsp://h/x", "hfov": 76}),
        ("CAMERA_FOV_STATUS", {"hfov": 76.0}),
        ("CAMERA_SETTINGS", {"zoomLevel": 0.0}),
    ):
        link.take(name, *CAM, json.dumps(fields))
    assert link.due(100.5) == []  # all fresh: nothing asked
    link.take("CAMERA_SETTINGS", *CAM, json.dumps({"zoomLevel": 40.0}))
    assert link.due(100.6) == ["CAMERA_FOV_STATUS"]
    assert link.due(100.7) == []


def test_a_camera_heartbeat_names_whom_to_ask() -> None:
    link = CameraLink(CameraGeometry(60.0), Stamper("arrival"), lambda: 0.0)
    link.take("HEARTBEAT", 1, 1, json.dumps({"type": 2}))
    assert link.target() is None
    link.take("HEARTBEAT", 1, 100, json.dumps({"type": 30}))
    assert link.target() == CAM
    assert set(link.due(0.0)) == {
        "CAMERA_INFORMATION", "VIDEO_STREAM_INFORMATION", "CAMERA_FOV_STATUS", "CAMERA_SETTINGS"
    }  # fmt: skip
    assert link.due(1.0) == []  # each waits for its next try


def test_configured_and_announced_geometry_disagreeing_is_degraded() -> None:
    g = CameraGeometry(60.0)
    assert geometry_health(g, CameraConfig()) is None  # nothing announced: no check
    g.take(STREAM, 0.0)
    check = geometry_health(g, CameraConfig())
    assert check is not None and check.level == "ok"
    wrong = geometry_health(g, CameraConfig(hfov_deg=60.0, width=1280, height=720))
    assert wrong is not None and wrong.level == "degraded"
    assert "hfov 60.0° configured, 76.0° announced" in wrong.reason
    assert "resolution 1280×720 configured, 1920×1080 announced" in wrong.reason
    near = geometry_health(g, CameraConfig(hfov_deg=74.0, fov_tolerance_deg=3.0))
    assert near is not None and near.level == "ok"
    fx = float(np.asarray(Intrinsics.from_fov(1920, 1080, 60.0, 40.0).fx)[0])
    calibrated = geometry_health(g, CameraConfig(fx=fx, fy=fx))
    assert calibrated is not None and "hfov 60.0° configured" in calibrated.reason


def test_the_fov_is_stamped_on_the_cameras_own_clock() -> None:
    """A FOV announcement held up on the link keeps the time the camera measured it; the
    messages that are no time series are not stamped (no "unaligned" samples counted)."""
    arrival = [100.0]
    stamper = Stamper("autopilot")
    link = CameraLink(CameraGeometry(60.0), stamper, lambda: arrival[0])
    link.take("CAMERA_FOV_STATUS", *CAM, json.dumps({"time_boot_ms": 1000, "hfov": 76.0}))
    arrival[0] = 101.5  # measured 1 s later, arrived 1.5 s later: 0.5 s late
    link.take("CAMERA_FOV_STATUS", *CAM, json.dumps({"time_boot_ms": 2000, "hfov": 30.0}))
    latest = link.geometry.fov.latest()
    assert latest is not None and latest[0] == 101.0
    assert link.geometry.fov_at(100.9) == (76.0, None)
    link.take("VIDEO_STREAM_INFORMATION", *CAM, json.dumps({"uri": "rtsp://h/x"}))
    assert stamper.unaligned == 0
