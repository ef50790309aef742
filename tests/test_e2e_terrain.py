"""End to end over terrain: `sitl/scenarios/slope.toml` (a person on a 20 % slope) flown by the
fake autopilot, rendered by the scene camera, through the real daemon and its ONNX model.

With the scene's DEM in `[geo] dem` the confirmed person is within 1 m (and the alert goes
out); the same flight without it (flat ground at home's altitude) puts the person ≥ 10 m
away. Rendered at half resolution to stay fast in CI.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sard.config import SardConfig, parse_config
from sitl.demo import run_demo

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def base(model: str) -> SardConfig:
    return parse_config({"detect": {"model": model}, "alerts": {"geocode": False}})


async def test_the_slope_demo_finds_the_person_with_the_dem_and_not_flat(
    model: str, tmp_path: Path
) -> None:
    dem = await run_demo("slope", workdir=tmp_path / "dem", scale=0.5, deadline_s=60,
                         base=base(model))  # fmt: skip
    assert dem.passed, dem.reasons
    assert dem.alerts_delivered == 1
    (found,) = dem.persons_found_m
    assert found is not None and found < 1.0
    assert dem.alert_terrain == "dem"  # the alert's fix.terrain
    assert set(dem.fix_terrain) == {"dem"}  # /metrics: sard_fix_terrain_total{terrain="dem"}

    flat = await run_demo("slope", workdir=tmp_path / "flat", scale=0.5, deadline_s=30,
                          base=base(model), terrain=False, linger_s=0.0)  # fmt: skip
    (found_flat,) = flat.persons_found_m
    assert found_flat is not None and found_flat >= 10.0
    assert flat.alert_terrain == "flat-home"
    assert set(flat.fix_terrain) == {"flat-home"}
