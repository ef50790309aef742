"""End to end on loopback: the demo scenario, and the same flight under faults.

Each run: the fake autopilot flies `sitl/scenarios/demo.toml`, the scene camera renders what
its camera sees on the same clock, the real service detects, geolocates, tracks and reports,
and the receiver verifies signatures. Rendered at half resolution to stay fast in CI.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from model_support import bundled_model

from sard.config import SardConfig, parse_config
from sard.detect.manifest import sha256_file
from sard.detect.store import BUNDLED_MODELS
from sitl.demo import MAX_FIX_ERROR_M, DemoFaults, default_scenario, run_demo

pytestmark = pytest.mark.e2e


def base(model: str) -> SardConfig:
    return parse_config({"detect": {"model": model}, "alerts": {"geocode": False}})


async def test_demo_passes_with_one_alert_near_the_person(model: str, tmp_path: Path) -> None:
    summary = await run_demo(workdir=tmp_path, scale=0.5, deadline_s=60, base=base(model))
    doc = summary.to_json()
    assert summary.passed, summary.reasons
    assert doc["alerts_delivered"] == 1
    assert doc["alert_error_m"] is not None and doc["alert_error_m"] < 3.0
    assert any(t.startswith("SAR PERSON ") for t in doc["statustext_received"])
    assert doc["tracks"] and all(
        {"lat", "lon", "sigma_m", "error_m"} <= t.keys() for t in doc["tracks"]
    )
    assert len(doc["persons_found_m"]) == 1 and doc["persons_found_m"][0] < MAX_FIX_ERROR_M
    assert doc["annotated_frame"]
    assert await asyncio.to_thread(Path(doc["annotated_frame"]).is_file)


async def test_webhook_503_then_200_delivers_once(model: str, tmp_path: Path) -> None:
    # the alert is raised ~12 s in (after the flight out; the ardupilot profile streams only
    # once sard has asked): the webhook answers 503 until it is
    faults = DemoFaults(webhook_503_s=20.0)
    summary = await run_demo(
        workdir=tmp_path, scale=0.5, deadline_s=60, base=base(model), faults=faults
    )
    assert summary.passed, summary.reasons
    assert summary.webhook_attempts >= 2  # refused at least once, then delivered
    assert len(set(summary.alert_ids)) == 1


async def test_link_black_holed_mid_flight(model: str, tmp_path: Path) -> None:
    # the person comes into view once the vehicle has climbed and flown out (~9 s)
    faults = DemoFaults(link_blackhole_at_s=9.0, link_blackhole_s=5.0)
    summary = await run_demo(
        workdir=tmp_path, scale=0.5, deadline_s=60, base=base(model), faults=faults
    )
    assert summary.passed, summary.reasons
    assert summary.detections_without_pose > 0  # no fix was made from a stale pose


async def test_camera_cut_mid_flight(model: str, tmp_path: Path) -> None:
    faults = DemoFaults(camera_cut_at_s=1.0, camera_cut_s=3.0)
    summary = await run_demo(
        workdir=tmp_path, scale=0.5, deadline_s=60, base=base(model), faults=faults
    )
    assert summary.passed, summary.reasons
    assert summary.camera_restarts >= 1


@pytest.fixture
def fresh_machine(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A fresh machine: no ../shared model in the environment, an empty model store."""
    monkeypatch.delenv("SARD_MODEL", raising=False)
    monkeypatch.delenv("STATE_DIRECTORY", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))


@pytest.mark.usefixtures("fresh_machine")
async def test_rgb_demo_runs_on_the_projects_own_model(tmp_path: Path) -> None:
    """With nothing configured and nothing from ../shared, `sard demo` runs the RGB scene on
    the committed RGB model (models/rgb/, WiSE-FT YOLO11n): the default detects the person."""
    bundled_model("rgb")
    assert await asyncio.to_thread(default_scenario) == "demo"
    summary = await run_demo(workdir=tmp_path / "demo", scale=0.5, deadline_s=60)
    assert summary.passed, summary.reasons
    assert summary.alerts_delivered == 1
    assert summary.alert_error_m is not None and summary.alert_error_m < 3.0
    # the model by name and hash, not the path the demo's config holds (issue 16 §5)
    model = BUNDLED_MODELS["rgb"]
    digest = await asyncio.to_thread(sha256_file, model)
    assert summary.alert_model == f"{model.stem} sha256:{digest[:12]}"


@pytest.mark.usefixtures("fresh_machine")
async def test_thermal_demo_runs_on_the_projects_own_model(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without any RGB model (an RGB-less install) `sard demo` falls back to the thermal scene,
    detected by the committed thermal model (models/thermal/), which finds both people.

    The alert goes out on the first confirmed track, and early in the climb the two people are
    large and near each other in the image: for a few frames the model can box both as one, and
    a track confirmed on that box lies between them (1.54 m from the nearer, sigma 1.33 m, in
    one CI run). So the alert is held to the demo's own bound, and the accuracy claim is made on
    the fused tracks: each person has one within a metre."""
    monkeypatch.setitem(BUNDLED_MODELS, "rgb", tmp_path / "no-rgb-model.onnx")
    bundled_model("thermal")
    assert await asyncio.to_thread(default_scenario) == "thermal"
    summary = await run_demo("thermal", workdir=tmp_path / "demo", deadline_s=60)
    assert summary.passed, summary.reasons
    assert summary.alerts_delivered == 1 and len(summary.persons_planted) == 2
    assert summary.alert_error_m is not None and summary.alert_error_m <= MAX_FIX_ERROR_M
    assert all(t.error_m <= MAX_FIX_ERROR_M for t in summary.tracks)
    found = summary.persons_found_m
    assert len(found) == 2 and all(d is not None and d < 1.0 for d in found), summary.tracks
