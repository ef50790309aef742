"""The launch gate (`sard.alerts.gate`) in the running daemon.

`LaunchGuard` reads the vehicle's state off the hub (landed state, height above home, home),
remembers the take-off point (where the vehicle was when it armed on the ground), and keeps the
record of who was withheld and why, so the crew is still seen to be tracked: one
``alert_withheld`` line per track and reason, counts for ``sard_alerts_withheld_total{reason}``
and the ``launch_gate`` check of ``/healthz``.

A withheld track is not barred for good: every report is judged afresh, and a track whose fix
now passes every gate (the vehicle climbed, the fix settled far from home) raises the alert as
any other (logged as ``alert_gate_opened``). The crew's own track stays near home, so it stays
withheld; a person found later, far out, is a new track and is judged on its own fix.
"""

from __future__ import annotations

import asyncio
import math
from collections import Counter

import structlog

from sard.alerts.gate import REASONS, GateRule, Reason, Vehicle, withheld
from sard.config.alerts import AlertsConfig
from sard.earth import LatLon, distance_m
from sard.health import Check
from sard.telemetry.buffer import PositionSample
from sard.telemetry.hub import TelemetryHub
from sard.track import GroundPoint

log = structlog.get_logger("sard.service")

POSITION_WAIT_S = 0.2
"""Poll period while an armed vehicle has sent no position yet (the take-off point waits)."""


class LaunchGuard:
    """Judges each confirmed person against the launch gate; shared by alerts and marking."""

    def __init__(self, hub: TelemetryHub, config: AlertsConfig) -> None:
        self._hub = hub
        self.rule = GateRule.from_config(config)
        self.take_off: LatLon | None = None
        """Where the vehicle was when it last armed on the ground (None before, or when sard
        first heard "armed" with the vehicle already flying)."""
        self.counts: Counter[Reason] = Counter()
        """Tracks withheld, by reason (a track counts once per reason)."""
        self._held: dict[int, Reason] = {}
        """Track → the reason it was last withheld on (removed once it passes)."""
        self._counted: set[tuple[int, Reason]] = set()

    def vehicle(self) -> Vehicle:
        """The vehicle now, as the gate sees it."""
        state = self._hub.state()
        position = self._hub.latest_position()
        height = position.alt_rel_m if position is not None else None
        sites: list[LatLon] = []
        if state.home is not None:
            sites.append((state.home[0], state.home[1]))
        if self.take_off is not None:
            sites.append(self.take_off)
        return Vehicle(
            in_air=state.in_air,
            height_m=height if height is not None and math.isfinite(height) else None,
            sites=sites,
        )

    def check(self, where: GroundPoint) -> Reason | None:
        """Why a person at ``where`` raises nothing now (None: the gate is open)."""
        return withheld(self.rule, self.vehicle(), (where.lat_deg, where.lon_deg), where.sigma_m)

    def judge(self, track_id: int, where: GroundPoint) -> Reason | None:
        """`check`, with the record: logged and counted once per track and reason."""
        vehicle = self.vehicle()
        fix = (where.lat_deg, where.lon_deg)
        reason = withheld(self.rule, vehicle, fix, where.sigma_m)
        was = self._held.get(track_id)
        if reason is None:
            if was is not None:
                del self._held[track_id]
                log.info("alert_gate_opened", track=track_id, was=was)
            return None
        self._held[track_id] = reason
        if (track_id, reason) not in self._counted:
            self._counted.add((track_id, reason))
            self.counts[reason] += 1
            from_home = [round(distance_m(site, fix), 1) for site in vehicle.sites]
            log.info(
                "alert_withheld",
                track=track_id,
                reason=reason,
                in_air=vehicle.in_air,
                height_m=None if vehicle.height_m is None else round(vehicle.height_m, 1),
                from_sites_m=from_home,
                sigma_m=round(where.sigma_m, 2),
            )
        return reason

    async def run(self) -> None:
        """Record the take-off point at each arming (once the vehicle's position is known).

        Only a vehicle still on the ground gives one: the landed state says so, or, where none
        is reported, it is below ``min_height_m`` (at least 1 m). A daemon that (re)starts
        mid-flight first hears "armed" with the vehicle out over the search area; taking that
        point would exclude the ground right under the camera, so it keeps home only.
        """
        await self._hub.wait_connected(None)
        async for armed in self._hub.armed_changes():
            if not armed:
                continue
            position = await self._position()
            in_air = self._hub.state().in_air
            low = position.alt_rel_m < max(self.rule.min_height_m, 1.0)
            if in_air is True or (in_air is None and not low):
                self.take_off = None
                log.info("take_off_point_unknown", reason="armed in the air (sard started "
                         "mid-flight)", height_m=round(position.alt_rel_m, 1))  # fmt: skip
                continue
            self.take_off = (position.lat_deg, position.lon_deg)
            log.info("take_off_point_recorded", lat=round(position.lat_deg, 7),
                     lon=round(position.lon_deg, 7))  # fmt: skip

    async def _position(self) -> PositionSample:
        """The vehicle's latest position, once there is one (the hub has no event for it)."""
        while True:
            position = self._hub.latest_position()
            if position is not None:
                return position
            await asyncio.sleep(POSITION_WAIT_S)

    def health(self) -> Check:
        """Always ok: a withheld crew is sard working as meant; the counts show it is seeing."""
        held = ", ".join(f"{r} {self.counts[r]}" for r in REASONS if self.counts[r])
        now = f"; holding track(s) {', '.join(map(str, sorted(self._held)))}" if self._held else ""
        return Check.ok("launch_gate", f"withheld: {held}{now}" if held else "nothing withheld")
