"""A fixed-mount camera (issue 16): the whole daemon on loopback, the fake autopilot flying
`sitl/scenarios/fixed-mount.toml` with no gimbal, the camera pitched −60° on the body, and a
real verifying receiver. With ``camera.mount = "fixed"`` the person is located from the
vehicle's attitude and the mount; told ``mount = "gimbal"`` instead, sard still reports the
person (position unknown, the drone's position) and says why in health."""

from __future__ import annotations

from pathlib import Path

import pytest
from structlog.testing import capture_logs

from sard.config import SardConfig, parse_config
from sitl.demo import MAX_FIX_ERROR_M, DemoFaults, run_demo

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
