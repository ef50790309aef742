"""ArduPilot's TERRAIN_REPORT against the DEM and the altitude (`sard.geo.terrain_check`,
`sard.service.terrain`, `terrain_health`): the rules, then live over MAVLink/UDP to the fake
autopilot, which reports its ground flat at home's altitude (offset by `offset_terrain`)."""

from __future__ import annotations

import asyncio
import contextlib
import math
from pathlib import Path

import numpy as np
import pytest
import structlog
from dem_support import write_hgt
from hypothesis import given
from hypothesis import strategies as st
from link_support import POSITION, connected_hub

from sard.config.geo import GeoConfig
from sard.geo.dem import Dem
from sard.geo.terrain_check import TerrainReport, compare
from sard.service.health import daemon_health, terrain_health
from sard.service.terrain import TerrainCrossCheck
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.scenario import Scenario

FIELDS = {"lat": 502942490, "lon": 186733230, "terrain_height": 260.0, "current_height": 30.0}


def report(ground: float = 260.0, height: float = 30.0) -> TerrainReport:
    found = TerrainReport.from_fields(FIELDS | {"terrain_height": ground, "current_height": height})
    assert found is not None
    return found


def flat_dem(directory: Path, height_m: float) -> Dem:
    """The tile under the scenario's home, flat at ``height_m``."""
    write_hgt(directory, 50, 18, lambda la, _lo: np.full(la.shape, height_m))
    return Dem.open([directory])


def test_report_fields_are_deg_e7_and_bad_ones_are_refused() -> None:
    r = report()
    assert (r.lat_deg, r.lon_deg) == pytest.approx((50.294249, 18.673323))
    assert TerrainReport.from_fields(FIELDS | {"current_height": math.nan}) is None
    assert TerrainReport.from_fields(FIELDS | {"lat": "x"}) is None
    assert TerrainReport.from_fields(FIELDS | {"lat": 0, "lon": 0}) is None  # no position yet
    assert TerrainReport.from_fields({k: v for k, v in FIELDS.items() if k != "lon"}) is None


def test_agreeing_report_is_ok_with_the_differences() -> None:
    found = compare(report(262.0, 28.0), 260.0, 290.0)
    assert found is not None and not found.disagrees(15.0)
    check = terrain_health(found, 15.0)
    assert check is not None and check.level == "ok"
    assert "+2.0 m" in check.reason and "-2.0 m" in check.reason


def test_ground_beyond_threshold_is_degraded_with_both_numbers() -> None:
    found = compare(report(290.0, 0.0), 260.0, 290.0)
    check = terrain_health(found, 15.0)
    assert check is not None and check.level == "degraded"
    assert "290.0 m vs DEM 260.0 m" in check.reason and "+30.0 m" in check.reason


def test_altitude_off_alone_is_degraded() -> None:
    # the grounds agree; the autopilot's height above it does not match its AMSL altitude
    found = compare(report(260.0, 60.0), 260.0, 290.0)
    assert found is not None and found.disagrees(15.0)
    assert found.height_diff_m == pytest.approx(30.0)


def test_no_dem_height_no_report_or_off_is_no_check() -> None:
    assert compare(report(), math.nan, 290.0) is None
    assert terrain_health(None, 15.0) is None
    assert terrain_health(compare(report(400.0), 260.0, 290.0), 0.0) is None
    names = [c.name for c in daemon_health(model="m", slow=None, camera=None, link=None,
                                           staleness_s=1.0).checks]  # fmt: skip
    assert "terrain" not in names


@given(
    dem=st.floats(-400, 8000),
    alt=st.floats(-400, 9000),
    off=st.floats(-100, 100),
    threshold=st.floats(0.5, 1000),
)
def test_disagreement_is_exactly_the_offset_of_the_ground(
    dem: float, alt: float, off: float, threshold: float
) -> None:
    """An autopilot consistent with its own altitude, its ground off by ``off``: both
    differences are ``off`` (with opposite signs), so it disagrees iff |off| > threshold."""
    ground = dem + off
    found = compare(report(ground, alt - ground), dem, alt)
    assert found is not None
    assert found.ground_diff_m == pytest.approx(off, abs=1e-6)
    assert found.height_diff_m == pytest.approx(-off, abs=1e-6)
    if abs(abs(off) - threshold) > 1e-6:
        assert found.disagrees(threshold) == (abs(off) > threshold)


def test_threshold_is_bounded() -> None:
    assert GeoConfig().terrain_check_m == 15.0
    with pytest.raises(ValueError, match="terrain_check_m"):
        GeoConfig(terrain_check_m=-1)
    with pytest.raises(ValueError, match="terrain_check_m"):
        GeoConfig(terrain_check_m=5000)


@pytest.mark.parametrize(("offset_m", "level"), [(0.0, "ok"), (40.0, "degraded")])
async def test_live_terrain_report_checks_the_dem(
    tmp_path: Path, offset_m: float, level: str
) -> None:
    sc = Scenario()
    home = sc.origin.alt_amsl_m
    dem = await asyncio.to_thread(flat_dem, tmp_path, home)  # file I/O: off the loop
    check = TerrainCrossCheck(15.0)
    with (
        structlog.testing.capture_logs() as logs,
        FakeAutopilot(f"udpout://127.0.0.1:{free_udp_port()}", scenario=sc) as fake,
    ):
        fake.offset_terrain(offset_m)
        async with connected_hub(fake, ready=POSITION) as hub:
            task = asyncio.create_task(check.run(hub, dem))
            try:
                await wait_for(lambda: check.check() is not None, 8.0, "a terrain check")
                found, first = check.check(), check.latest
                assert found is not None and found.level == level, found
                # a second report, still disagreeing or not: the episode is logged once
                await wait_for(lambda: check.latest is not first, 5.0, "a second comparison")
            finally:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
                await asyncio.to_thread(dem.close)
    said = [e for e in logs if e["event"] == "terrain_disagrees"]
    assert len(said) == (1 if level == "degraded" else 0)


@pytest.mark.parametrize("dem", [True, False])
async def test_with_a_dem_sard_asks_stock_ardupilot_for_terrain_reports(dem: bool) -> None:
    """ArduPilot's `ardupilot` profile streams nothing unasked: without the request there is no
    TERRAIN_REPORT, and the cross-check never runs on a stock autopilot."""
    with FakeAutopilot(f"udpout://127.0.0.1:{free_udp_port()}", scenario=Scenario(),
                       profile="ardupilot") as fake:  # fmt: skip
        async with connected_hub(fake, ready=POSITION, terrain=dem) as hub:
            if dem:
                await wait_for(lambda: hub.terrain is not None, 8.0, "a TERRAIN_REPORT")
            else:
                await asyncio.sleep(3.0)  # what the request would take: nothing may come
                assert hub.terrain is None
    asked = [c for c in fake.commands if c.command == 511 and c.params[0] == 136]
    assert bool(asked) == dem


async def test_without_a_dem_the_check_ends_at_once() -> None:
    check = TerrainCrossCheck(15.0)
    await asyncio.wait_for(check.run(None, None), 1.0)  # type: ignore[arg-type]
    assert check.check() is None
