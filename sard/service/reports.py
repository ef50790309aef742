"""What the pipeline hands its outputs: a confirmed person (`PersonReport`) and the three kinds
of output that take it — the autopilot link (`Reporter`: STATUSTEXT, ROI/waypoint), the session's
webhook alert (`AlertSink`) and every other channel (`PersonSink`: TAK, MQTT, files). The daemon
(`sard.service.daemon`) knows them by these protocols only; `sard.service.wiring` builds them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

from sard.camera import Frame
from sard.health import Check
from sard.service.pipeline import CameraPose, DroneAt, FrameOutcome
from sard.track import GroundPoint, Track


@dataclass(frozen=True, slots=True)
class PersonReport:
    """A confirmed person, as the message stages need it."""

    track: Track
    where: GroundPoint | None
    """The track's position when it was reported (the track object keeps changing); None: the
    person is confirmed but not located (``no_fix_reason``), and ``drone`` is where to look."""
    frame: Frame
    outcome: FrameOutcome
    pose: CameraPose | None
    confidence: float
    drone: DroneAt | None = None
    """Where the vehicle was at the frame (from ``pose`` where there is one)."""
    no_fix_reason: str | None = None


Reported = Literal["sent", "rate_limited", "off", "failed", "awaiting_fix"]
"""What became of one person report's STATUSTEXT: sent with the link up, held back by
``mavlink.statustext_interval_s`` (the same track reported too recently), or failed."""


class Reporter(Protocol):
    """Tells the autopilot and ground station (STATUSTEXT, ROI/waypoint)."""

    async def report(self, person: PersonReport) -> Reported: ...

    def score_threshold(self) -> float | None:
        """The detector's score threshold in force (a ground station may change it), or None
        for the configured one."""
        ...

    async def run(self) -> None:
        """Work that must not hold up `report` (the marking), for as long as the service runs."""
        ...


class AlertSink(Protocol):
    """Raises the webhook alert (once per session) and runs its durable sender.

    ``raise_alert`` is called for every frame in which a confirmed person is seen (with a
    position, or without: `PersonReport.where` None); the sink decides whether this is the
    session's alert (and returns its id) or not.
    """

    async def raise_alert(self, person: PersonReport) -> str | None: ...

    async def run(self) -> None: ...

    def checks(self) -> list[Check]: ...


class PersonSink(Protocol):
    """A channel that carries every confirmed-person update besides the autopilot link and the
    webhook (Cursor-on-Target to TAK, MQTT for a fleet, map files): the same fix, ``sigma_m``,
    confidence and time. ``offer`` is called from the tracking stage for every frame in which a
    confirmed person is seen and must not block (a bounded queue of the sink's own, the oldest
    dropped and counted); ``run`` is the sink's task in the service's TaskGroup, for as long as
    the service runs; ``checks`` its part of `/healthz`."""

    name: str
    """The sink's task name (``"tak"``, ``"mqtt"``…): logs, `/healthz`, a failing task's name."""

    def offer(self, person: PersonReport) -> None: ...

    async def run(self) -> None: ...

    def checks(self) -> list[Check]: ...


def where_fields(track: Track) -> dict[str, float]:
    """A track's fused position as log fields (none while it has no position)."""
    pos = track.position
    if pos is None:
        return {}
    return {"lat": round(pos.lat_deg, 7), "lon": round(pos.lon_deg, 7), "sigma_m": pos.sigma_m}
