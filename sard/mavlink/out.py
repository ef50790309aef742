"""`MavlinkOut`: tell the autopilot and the ground station about a person.

Every report sends a STATUSTEXT, rate-limited per target and across targets (`statustext`): at
``severity`` (WARNING) for the first report of a person that goes out, at ``update_severity``
(NOTICE) after that — ALERT every 10 s per track buried the autopilot's failsafe messages at the
ground station. The first report of a track also does the configured marking (`marking`: ROI or
waypoint) and reports its outcome by a second STATUSTEXT. The daemon defers the marking
(``mark_now=False``) to `run_marks`, its own task: a mission transfer can take a minute on a
slow link, and the text to the ground station must never wait on it. Nothing here raises on link
loss: each call returns what happened, and the counters in `stats` feed health and metrics; a
text is not "sent" while the hub says the link is down.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass

import structlog
from mavsdk.asyncio import MavsdkError, System
from mavsdk.asyncio.plugins.mavlink_direct.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.server_utility.server_utility import ServerUtilityAsync

from sard.config.link import MavlinkConfig
from sard.mavlink.marking import MarkOutcome, mark_roi, mark_waypoint
from sard.mavlink.statustext import RateLimiter, clean, person_text, severity
from sard.telemetry.hub import TelemetryHub
from sard.telemetry.state import LinkDown

log = structlog.get_logger("sard.mavlink")

RATE_LIMITED = "rate-limited"
"""`ReportOutcome.skipped` of a report held back by ``statustext_interval_s`` or
``statustext_global_interval_s``."""
ANY_TARGET = "any target"
"""The global limiter's one key."""
MAX_REMEMBERED = 4096
"""Targets remembered as reported (their next text is an update); the oldest are forgotten."""

MAX_PENDING_MARKS = 16
"""Targets waiting for their ROI or waypoint; beyond that a report waits for the next one."""


@dataclass(frozen=True, slots=True)
class ReportOutcome:
    sent: bool
    """The STATUSTEXT went out."""
    text: str
    skipped: str | None = None
    """Why nothing was sent (``rate-limited``, ``link down: …``)."""
    mark: MarkOutcome | None = None


@dataclass
class OutStats:
    sent: int = 0
    failed: int = 0
    rate_limited: int = 0
    marks_ok: int = 0
    marks_failed: int = 0
    last_error: str | None = None


@dataclass
class _Plugins:
    system: System
    utility: ServerUtilityAsync
    mission: MissionRawAsync
    direct: MavlinkDirectAsync


class MavlinkOut:
    """Reports people to the autopilot/GCS over the hub's MAVSDK system."""

    def __init__(
        self,
        hub: TelemetryHub,
        config: MavlinkConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.hub = hub
        self.config = config
        self.stats = OutStats()
        self._limiter = RateLimiter(config.statustext_interval_s, clock=clock)
        self._global = RateLimiter(config.statustext_global_interval_s, clock=clock)
        self._reported: dict[Hashable, None] = {}
        """Targets whose first report went out, oldest first."""
        self._plugins: _Plugins | None = None
        self._marked: set[Hashable] = set()
        self._mark_lock = asyncio.Lock()
        self._marks: asyncio.Queue[tuple[Hashable, float, float, float]] = asyncio.Queue(
            maxsize=MAX_PENDING_MARKS
        )
        self._pending: set[Hashable] = set()

    def _get_plugins(self) -> _Plugins:
        # Plugins live as long as the hub's System: MAVSDK destroys them with it, after the
        # hub has waited for their in-flight calls. Destroying them here could free one that
        # an executor thread is still inside.
        system = self.hub.system
        if self._plugins is None or self._plugins.system is not system:
            self._plugins = _Plugins(
                system,
                ServerUtilityAsync(system),
                MissionRawAsync(system),
                MavlinkDirectAsync(system),
            )
        return self._plugins

    async def send_text(self, text: str, level: str = "info") -> bool:
        """Send one STATUSTEXT (chunked by MAVSDK past 50 characters); False if it failed.

        While the hub has no heartbeat the text is still handed to MAVSDK (on a lossy link the
        heartbeats may be what was lost, and a text that arrives costs nothing), but it is not
        counted as sent: MAVSDK takes it either way and cannot tell."""
        kind = severity(level)
        text = clean(text)
        try:
            heard = self.hub.connected
            plugins = self._get_plugins()
            await self.hub.call(
                lambda: plugins.utility.send_status_text(kind, text),
                timeout_s=self.config.command_timeout_s,
            )
            if not heard:
                raise LinkDown("no autopilot heartbeat")
        except (LinkDown, MavsdkError, RuntimeError, TimeoutError) as err:
            self.stats.failed += 1
            self.stats.last_error = f"{type(err).__name__}: {err}"
            log.warning("statustext_failed", text=text, error=self.stats.last_error)
            return False
        self.stats.sent += 1
        return True

    async def report_person(
        self,
        lat_deg: float,
        lon_deg: float,
        confidence: float,
        sigma_m: float | None = None,
        track_id: int | str | None = None,
        *,
        alt_m: float = 0.0,
        mark_now: bool = True,
        mark: bool = True,
    ) -> ReportOutcome:
        """STATUSTEXT the fix (≤ one per ``statustext_interval_s`` per track, ≤ one per
        ``statustext_global_interval_s`` in all) and mark it once.

        ``alt_m`` is the target's altitude above home (0 for a person on flat ground), used by
        the ROI. With ``mark_now=False`` the marking is queued for `run_marks` and the outcome's
        ``mark`` is None. ``mark=False`` sends the text but does not mark (the launch gate holds
        this person back: `sard.alerts.gate`); a later report may mark it. Invalid coordinates
        raise `InputError`; link problems never raise.
        """
        text = person_text(lat_deg, lon_deg, confidence, sigma_m=sigma_m, track_id=track_id)
        key: Hashable = (
            track_id if track_id is not None else ("fix", round(lat_deg, 4), round(lon_deg, 4))
        )
        if not (self._limiter.ready(key) and self._global.ready(ANY_TARGET)):
            self.stats.rate_limited += 1
            return ReportOutcome(False, text, skipped=RATE_LIMITED)
        self._limiter.take(key)
        self._global.take(ANY_TARGET)
        first = key not in self._reported
        level = self.config.severity if first else self.config.update_severity
        sent = await self.send_text(text, level)
        if sent and first:
            self._reported[key] = None
            if len(self._reported) > MAX_REMEMBERED:
                del self._reported[next(iter(self._reported))]
        log.info(
            "person_reported",
            lat=lat_deg,
            lon=lon_deg,
            confidence=confidence,
            sigma_m=sigma_m,
            track=track_id,
            sent=sent,
            severity=level,
        )
        marked = None
        if mark and self.config.mark != "none" and key not in self._marked:
            if mark_now:
                marked = await self._mark(key, lat_deg, lon_deg, alt_m)
            elif key not in self._pending and not self._marks.full():
                self._pending.add(key)
                self._marks.put_nowait((key, lat_deg, lon_deg, alt_m))
        return ReportOutcome(sent, text, None if sent else self.stats.last_error, marked)

    async def run_marks(self) -> None:
        """Mark the queued targets one at a time, for as long as the service runs."""
        while True:
            key, lat, lon, alt_m = await self._marks.get()
            try:
                await self._mark(key, lat, lon, alt_m)
            finally:
                self._pending.discard(key)

    async def _mark(self, key: Hashable, lat: float, lon: float, alt_m: float) -> MarkOutcome:
        async with self._mark_lock:  # mission transfers must never overlap
            if key in self._marked:
                return MarkOutcome(self.config.mark, True, "already marked")
            try:
                plugins = self._get_plugins()
            except LinkDown as err:
                outcome = MarkOutcome(self.config.mark, False, str(err))
            else:
                if self.config.mark == "roi":
                    outcome = await mark_roi(self.hub, plugins.direct, lat, lon, alt_m)
                else:
                    outcome = await mark_waypoint(
                        self.hub, plugins.mission, lat, lon, hold_s=self.config.waypoint_hold_s
                    )
            if outcome.ok:
                self._marked.add(key)
                self.stats.marks_ok += 1
                log.info("target_marked", mode=outcome.mode, detail=outcome.detail, track=key)
            else:
                self.stats.marks_failed += 1
                log.warning(
                    "target_mark_failed", mode=outcome.mode, detail=outcome.detail, track=key
                )
        label = f"trk {key}" if not isinstance(key, tuple) else "fix"
        if outcome.ok:
            await self.send_text(f"SAR MARK {outcome.mode} ok {label}: {outcome.detail}", "notice")
        else:
            await self.send_text(
                f"SAR MARK {outcome.mode} FAILED {label}: {outcome.detail}", "warning"
            )
        return outcome
