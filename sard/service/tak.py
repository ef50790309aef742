"""`[tak]` in the daemon: a `PersonSink` that hands each located person to the CoT sender
(`sard.integrations.tak`), and where the drone is, from the telemetry hub."""

from __future__ import annotations

import math
import time

from sard.alerts.payload import DronePose, Fix
from sard.config import SardConfig
from sard.health import Check, Metrics
from sard.integrations.cot import Person
from sard.integrations.tak import CotSender
from sard.service.reports import PersonReport, PersonSink
from sard.telemetry.hub import TelemetryHub


class TakSink:
    """Every located confirmed person as a CoT marker; a person without a fix has no place
    for one (the STATUSTEXT and the webhook report it, with the drone's position)."""

    name = "tak"

    def __init__(self, sender: CotSender, model: str) -> None:
        self.sender = sender
        self._model = model

    def offer(self, person: PersonReport) -> None:
        where = person.where
        if where is None:
            return
        pose, at = person.pose, person.drone
        if pose is not None:
            drone: DronePose | None = DronePose(
                pose.lat_deg, pose.lon_deg, pose.alt_amsl_m, pose.alt_m, pose.heading_deg
            )
        elif at is not None:
            drone = DronePose(at.lat_deg, at.lon_deg, at.alt_amsl_m, at.alt_rel_m, at.heading_deg)
        else:
            drone = None
        self.sender.offer_person(
            Person(
                track_id=person.track.track_id,
                fix=Fix(where.lat_deg, where.lon_deg, where.sigma_m, where.terrain),
                confidence=person.confidence,
                seen_at=time.time() - (time.monotonic() - person.frame.t_capture),
                drone=drone,
                model=self._model,
            )
        )

    async def run(self) -> None:
        await self.sender.run()

    def checks(self) -> list[Check]:
        return self.sender.checks()


def drone_now(hub: TelemetryHub, staleness_s: float) -> DronePose | None:
    """The drone's newest position and heading, None if it is older than ``staleness_s``."""
    state = hub.state()
    age = state.streams["position"].age_s
    at = hub.latest_position()
    if at is None or age is None or age > staleness_s:
        return None
    heading = state.heading_deg
    return DronePose(
        at.lat_deg, at.lon_deg, at.alt_amsl_m, at.alt_rel_m,
        heading if heading is not None and math.isfinite(heading) else None,
    )  # fmt: skip


def tak_sinks(
    config: SardConfig, hub: TelemetryHub, metrics: Metrics, *, model: str
) -> list[PersonSink]:
    """The `[tak]` sink where it is enabled (none otherwise: nothing is sent)."""
    if not config.tak.enabled:
        return []
    staleness = config.telemetry.staleness_s
    sender = CotSender(config.tak, metrics, drone=lambda: drone_now(hub, staleness))
    return [TakSink(sender, model)]
