"""`LaunchGuard`: the launch gate in the daemon — the vehicle off the hub, the take-off point at
arming, and the record of who was withheld (log line, counts, the `launch_gate` health check)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from dataclasses import dataclass
from types import SimpleNamespace
from typing import cast

import numpy as np
import pymap3d
from structlog.testing import capture_logs

from sard.config import parse_config
from sard.earth import LatLon
from sard.service.launch import LaunchGuard
from sard.service.pipeline import DroneAt
from sard.service.reports import PersonReport
from sard.service.wiring import UNLOCATED_ALERT_AFTER_S, _at_drone, unlocated_too_soon
from sard.telemetry.buffer import PositionSample
from sard.telemetry.hub import TelemetryHub
from sard.track import GroundPoint

HOME = (50.294249, 18.673323, 260.0)


@dataclass
class _State:
    in_air: bool | None
    home: tuple[float, float, float] | None


class StubHub:
    """What `LaunchGuard` reads of the hub, set by the test."""

    def __init__(self) -> None:
        self.in_air: bool | None = False
        self.home: tuple[float, float, float] | None = HOME
        self.position: PositionSample | None = PositionSample(HOME[0], HOME[1], 0.0, HOME[2])
        self.armed: asyncio.Queue[bool] = asyncio.Queue()

    def state(self) -> _State:
        return _State(self.in_air, self.home)

    def latest_position(self) -> PositionSample | None:
        return self.position

    async def wait_connected(self, timeout_s: float | None = None) -> None:
        return None

    async def armed_changes(self) -> AsyncIterator[bool]:
        while True:
            yield await self.armed.get()


def at(north_m: float, sigma_m: float = 1.0) -> GroundPoint:
    lat, lon, _ = pymap3d.ned2geodetic(north_m, 0.0, 0.0, HOME[0], HOME[1], 0.0)
    return GroundPoint(float(lat), float(lon), np.eye(2) * sigma_m**2, sigma_m)


def guard(hub: StubHub, **alerts: float) -> LaunchGuard:
    cfg = parse_config({"alerts": alerts}).alerts
    return LaunchGuard(cast(TelemetryHub, hub), cfg)


def test_the_pilot_is_withheld_logged_once_per_reason_and_counted() -> None:
    hub = StubHub()
    g = guard(hub)
    pilot = at(5.0)
    with capture_logs() as logs:
        assert g.judge(1, pilot) == "on_ground"
        assert g.judge(1, pilot) == "on_ground"  # every frame: logged and counted once
        hub.in_air, hub.position = True, PositionSample(HOME[0], HOME[1], 3.0, HOME[2] + 3)
        assert g.judge(1, pilot) == "below_min_height"
        hub.position = PositionSample(HOME[0], HOME[1], 12.0, HOME[2] + 12)
        assert g.judge(1, pilot) == "near_home"
        assert g.judge(2, at(200.0)) is None
    withheld = [e for e in logs if e["event"] == "alert_withheld"]
    assert [(e["track"], e["reason"]) for e in withheld] == [
        (1, "on_ground"), (1, "below_min_height"), (1, "near_home")]  # fmt: skip
    assert withheld[-1]["from_sites_m"] == [5.0] and withheld[-1]["height_m"] == 12.0
    assert dict(g.counts) == {"on_ground": 1, "below_min_height": 1, "near_home": 1}
    check = g.health()
    assert check.name == "launch_gate" and check.level == "ok"
    assert check.reason == (
        "withheld: on_ground 1, below_min_height 1, near_home 1; holding track(s) 1"
    )


def test_a_withheld_track_raises_once_it_passes_every_gate() -> None:
    hub = StubHub()
    g = guard(hub)
    with capture_logs() as logs:
        assert g.judge(7, at(200.0)) == "on_ground"
        hub.in_air = True
        hub.position = PositionSample(HOME[0], HOME[1], 15.0, HOME[2] + 15)
        assert g.judge(7, at(200.0)) is None
    assert [e["was"] for e in logs if e["event"] == "alert_gate_opened"] == ["on_ground"]
    assert g.health().reason == "withheld: on_ground 1"


def test_defaults_off_and_unknown_state() -> None:
    hub = StubHub()
    hub.in_air, hub.home, hub.position = None, None, None
    assert guard(hub).judge(1, at(2.0)) is None  # nothing known: nothing withholds
    hub.in_air, hub.home = False, HOME
    off = guard(hub, min_height_m=0.0, exclusion_radius_m=0.0)
    assert off.judge(1, at(2.0)) == "on_ground"
    assert guard(hub, require_in_air=False, min_height_m=0.0).judge(1, at(2.0)) == "near_home"
    assert guard(hub).health().reason == "nothing withheld"


def take_off(g: LaunchGuard) -> LatLon | None:
    """Read through a call: the run task sets it while the test awaits."""
    return g.take_off


async def test_the_take_off_point_is_where_the_vehicle_armed() -> None:
    hub = StubHub()
    hub.home = None  # e.g. HOME_POSITION not received yet
    hub.position = None
    hub.in_air = False
    g = guard(hub)
    task = asyncio.create_task(g.run())
    try:
        await hub.armed.put(True)
        await asyncio.sleep(0.05)
        assert take_off(g) is None  # armed, but no position yet: waits for one
        far = at(1000.0)
        hub.position = PositionSample(far.lat_deg, far.lon_deg, 0.0, HOME[2])
        for _ in range(50):
            if take_off(g) is not None:
                break
            await asyncio.sleep(0.02)
        assert take_off(g) == (far.lat_deg, far.lon_deg)
        hub.in_air = True
        hub.position = PositionSample(far.lat_deg, far.lon_deg, 20.0, HOME[2] + 20)
        assert g.judge(3, at(1010.0)) == "near_home"
        assert g.judge(4, at(500.0)) is None
        # sard restarted mid-flight: "armed" arrives with the vehicle out over the search
        # area; that is no take-off point (it would exclude the ground under the camera)
        await hub.armed.put(False)
        await hub.armed.put(True)
        for _ in range(50):
            if take_off(g) is None:
                break
            await asyncio.sleep(0.02)
        assert take_off(g) is None
        assert g.judge(5, at(1010.0)) is None
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)


def test_a_person_without_a_fix_is_judged_at_the_drone() -> None:
    """No fix: in-air and height as they are, ``near_home`` by the drone's own position
    (`sard.service.wiring._at_drone`: sigma 0); nothing known of it: only in-air and height."""
    hub = StubHub()
    hub.in_air, hub.position = True, PositionSample(HOME[0], HOME[1], 12.0, HOME[2] + 12)
    g = guard(hub)

    def unlocated(north_m: float | None) -> PersonReport:
        drone = None
        if north_m is not None:
            lat, lon, _ = pymap3d.ned2geodetic(north_m, 0.0, 0.0, HOME[0], HOME[1], 0.0)
            drone = DroneAt(float(lat), float(lon), 12.0, HOME[2] + 12)
        return cast(PersonReport, SimpleNamespace(drone=drone))

    assert g.judge(1, _at_drone(unlocated(10.0))) == "near_home"  # the crew, seen from home
    assert g.judge(2, _at_drone(unlocated(40.0))) is None  # out over the search area
    assert g.judge(3, _at_drone(unlocated(None))) is None
    hub.position = PositionSample(HOME[0], HOME[1], 3.0, HOME[2] + 3)
    assert g.judge(3, _at_drone(unlocated(None))) == "below_min_height"


def test_a_person_without_a_fix_alerts_only_after_5_s_without_one() -> None:
    def person(tracked_s: float, located: bool) -> PersonReport:
        return cast(PersonReport, SimpleNamespace(
            where=at(50.0) if located else None,
            frame=SimpleNamespace(t_capture=100.0 + tracked_s),
            track=SimpleNamespace(first_seen=100.0),
        ))  # fmt: skip

    assert unlocated_too_soon(person(1.0, located=False))  # the gimbal may start any moment
    assert not unlocated_too_soon(person(UNLOCATED_ALERT_AFTER_S, located=False))
    assert not unlocated_too_soon(person(0.0, located=True))
