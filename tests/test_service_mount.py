"""A fixed-mount camera (issue 16): the whole daemon on loopback, the fake autopilot flying
`sitl/scenarios/fixed-mount.toml` with no gimbal, the camera pitched −60° on the body, and a
real verifying receiver. With ``camera.mount = "fixed"`` the person is located from the
vehicle's attitude and the mount; told ``mount = "gimbal"`` instead, sard still reports the
person (position unknown, the drone's position) and says why in health."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from structlog.testing import capture_logs

from sard.alerts.state import alerts_dir
from sard.config import SardConfig, parse_config
from sard.service.daemon import Service
from sitl.demo import MAX_FIX_ERROR_M, DemoFaults, run_demo, scenario_path
from sitl.scenario import load_scenario, pose_at_time

pytestmark = pytest.mark.e2e


def base(model: str) -> SardConfig:
    return parse_config({"detect": {"model": model}, "alerts": {"geocode": False}})


async def test_a_fixed_mount_pitched_60_down_raises_one_alert_within_3_m(
    model: str, tmp_path: Path
) -> None:
    summary = await run_demo(
        "fixed-mount", workdir=tmp_path, scale=0.5, deadline_s=90, base=base(model)
    )
    assert summary.passed, summary.reasons
    assert summary.alerts_delivered == 1
    assert summary.alert_error_m is not None and summary.alert_error_m < MAX_FIX_ERROR_M
    assert summary.detections_without_pose == 0  # no gimbal, and no pose refused for it
    assert not any("gimbal" in p or "mount" in p for p in summary.health), summary.health


def _mount_degraded(service: Service) -> bool:
    return any(p.startswith("mount: camera.mount = gimbal") for p in service.health().problems())


async def test_told_gimbal_without_one_the_person_is_reported_with_fix_null(
    model: str, tmp_path: Path
) -> None:
    """The issue's run: no gimbal, ``mount = "gimbal"`` (the default) and ``require_gimbal``:
    every pose is refused; the confirmed person still goes out — STATUSTEXT "position
    unknown" with the drone's position, the webhook alert with ``fix: null`` and the reason —
    and health is degraded naming the mount mismatch, with a warning at start-up."""
    with capture_logs() as logs:
        summary = await run_demo(
            "fixed-mount", workdir=tmp_path, scale=0.5, deadline_s=90, base=base(model),
            faults=DemoFaults(wrong_mount=True), until=_mount_degraded,
        )  # fmt: skip
    assert summary.alerts_delivered == 1
    assert summary.reasons == ["the alert has no fix: no pose: gimbal: no sample received"]
    payload = json.loads(
        (alerts_dir(tmp_path / "state") / f"{summary.alert_ids[0]}.json").read_text()
    )
    assert payload["fix"] is None
    assert payload["no_fix_reason"] == "no pose: gimbal: no sample received"
    drone = payload["drone"]
    hover = pose_at_time(load_scenario(scenario_path("fixed-mount")), 60.0)  # where it hovers
    assert (drone["lat"], drone["lon"]) == pytest.approx((hover.lat_deg, hover.lon_deg), abs=1e-5)
    assert drone["rel_alt_m"] == pytest.approx(12.0, abs=0.5)
    assert f"{drone['lat']:.7f}" in payload["links"]["osm"]  # where to look: the drone
    texts = [t for t in summary.statustext_received if t.startswith("SAR PERSON")]
    assert texts and all(t.startswith("SAR PERSON position unknown ") for t in texts), texts
    assert f"drone {drone['lat']:.6f},{drone['lon']:.6f}" in texts[0]
    assert "no pose: gimbal" in texts[0]
    assert any(p.startswith("mount: camera.mount = gimbal, but the autopilot announced no gimbal")
               for p in summary.health), summary.health  # fmt: skip
    events = [e["event"] for e in logs]
    assert events.count("person_unlocated") >= 1
    assert "camera_mount_mismatch" in events
    unlocated = [e for e in logs if e["event"] == "person_unlocated"]
    assert unlocated[0]["log_level"] == "warning"
    assert unlocated[0]["reason"] == "no pose: gimbal: no sample received"
