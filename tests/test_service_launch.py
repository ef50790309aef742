"""The launch crew (issue 16): the whole daemon on loopback, the fake autopilot flying
`sitl/scenarios/launch.toml`, a real verifying receiver. The pilot stands 5 m from home while
the vehicle arms and climbs; a second person stands 200 m out. Exactly one alert, for the
second person; the pilot is tracked, reported by STATUSTEXT and withheld, with the reason."""

from __future__ import annotations

from pathlib import Path

import pytest
from structlog.testing import capture_logs

from sard.alerts.gate import REASONS
from sard.config import SardConfig, parse_config
from sitl.demo import MAX_FIX_ERROR_M, run_demo

pytestmark = pytest.mark.e2e


def base(model: str) -> SardConfig:
    return parse_config({"detect": {"model": model}, "alerts": {"geocode": False}})


async def test_the_launch_crew_is_withheld_and_the_one_alert_goes_out_200_m_away(
    model: str, tmp_path: Path
) -> None:
    with capture_logs() as logs:
        summary = await run_demo(
            "launch", workdir=tmp_path, scale=0.5, deadline_s=90, base=base(model)
        )
    assert summary.passed, summary.reasons
    assert summary.alerts_delivered == 1
    # the alert's fix is the searched person's (the crew is not what `planted` counts)
    assert summary.alert_error_m is not None and summary.alert_error_m < MAX_FIX_ERROR_M
    raised = [e for e in logs if e["event"] == "alert_raised"]
    withheld = [e for e in logs if e["event"] == "alert_withheld"]
    assert len(raised) == 1
    assert withheld, "the pilot was never seen: the scenario did not exercise the gate"
    assert all(e["reason"] in REASONS for e in withheld)
    crew_tracks = {e["track"] for e in withheld}
    assert raised[0]["track"] not in crew_tracks
    assert sum(summary.alerts_withheld.values()) >= 1
    # the crew is still reported to the autopilot, with its near-home fix
    texts = summary.statustext_received
    assert any(f"trk {t} " in s for t in crew_tracks for s in texts), texts
