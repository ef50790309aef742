"""`MavlinkOut`: tell the autopilot and the ground station about a person.

Every report sends a STATUSTEXT, rate-limited per target and across targets (`statustext`;
none while the operator's ``SARD_STXT`` is 0): at ``severity`` (WARNING) for the first report of
a person that goes out, at ``update_severity`` (NOTICE) after that — ALERT every 10 s per track
buried the autopilot's failsafe messages at the ground station. The first report of a track
also does the configured marking (`marking`: ROI or waypoint) and reports its outcome by a
second STATUSTEXT. The daemon defers the marking (``mark_now=False``) to `run_marks`, its own
task: a mission transfer can take a minute on a slow link, and the text to the ground station
must never wait on it.

Marking never surprises a pilot: it is refused unless the operator's switch (``SARD_MARK``,
`sard.mavlink.params`) is 1, the vehicle is armed and in one of ``mark_modes``; a refusal is
logged and counted once per track and reason, and a later report of the track tries again.
An ROI is cleared ``mark_roi_clear_s`` after the last one was set, or as soon as the operator
switches marking off (`run_marks` does it).
Nothing here raises on link loss: each call returns what happened, and the counters in `stats`
feed health and metrics; a text is not "sent" while the hub says the link is down.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass

import structlog
from mavsdk.asyncio import MavsdkError, System
from mavsdk.asyncio.plugins.mavlink_direct.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.server_utility.server_utility import ServerUtilityAsync

from sard.config.link import MavlinkConfig
from sard.mavlink.marking import MarkOutcome, clear_roi, mark_roi, mark_waypoint
from sard.mavlink.params import RuntimeSettings
from sard.mavlink.rcswitch import rc_refusal
from sard.mavlink.statustext import RateLimiter, clean, person_text, severity, unlocated_text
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
OFF = "statustext off"
"""`ReportOutcome.skipped` while the operator's ``SARD_STXT`` is 0."""

SWITCH_POLL_S = 0.5
"""While an ROI is set, how often the operator's switch is looked at (off: the ROI is cleared)."""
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
    marks_refused: int = 0
    """Refusals by the gate (switch, armed, mode) and aborts (a changed mission)."""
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
        settings: RuntimeSettings | None = None,
        on_mark: Callable[[MarkOutcome], None] = lambda _outcome: None,
    ) -> None:
        self.hub = hub
        self.config = config
        self.settings = settings or RuntimeSettings(
            mark=config.mark_enabled, statustext=True, threshold=0.25
        )
        """What the operator switched (`sard.mavlink.params`): read at every report."""
        self._on_mark = on_mark
        """Every outcome once it is known (refusals once per track and reason): the metrics."""
        self._clock = clock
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
        self._refusals: set[tuple[Hashable, str]] = set()
        self._roi_clear_at: float | None = None
        self._roi_set = asyncio.Event()

    def _get_plugins(self) -> _Plugins:
        # The hub owns them (`TelemetryHub.plugin`) and destroys them after their in-flight
        # calls and before MAVSDK; destroying them here could free one that an executor thread
        # is still inside, and leaving them to the garbage collector can abort the process.
        system = self.hub.system
        if self._plugins is None or self._plugins.system is not system:
            hub = self.hub
            self._plugins = _Plugins(
                system,
                hub.plugin(ServerUtilityAsync),
                hub.plugin(MissionRawAsync),
                hub.plugin(MavlinkDirectAsync),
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

        ``alt_m`` is the target's ground in metres above home (0 where the ground is at home's
        height): the ROI's z, and the waypoint's ground under ``waypoint_height_m``. With
        ``mark_now=False`` the marking is queued for `run_marks` and the outcome's ``mark`` is
        None. ``mark=False`` sends the text but does not mark (the launch gate holds this
        person back: `sard.alerts.gate`); a later report may mark it. Invalid coordinates raise
        `InputError`; link problems never raise.
        """
        text = person_text(lat_deg, lon_deg, confidence, sigma_m=sigma_m, track_id=track_id)
        key: Hashable = (
            track_id if track_id is not None else ("fix", round(lat_deg, 4), round(lon_deg, 4))
        )
        if not self._limiter.ready(key):
            self.stats.rate_limited += 1
            return ReportOutcome(False, text, skipped=RATE_LIMITED)
        if self._global.ready(ANY_TARGET):
            sent = await self._report_text(key, text)
            skipped = None if sent else (self.stats.last_error if self.settings.statustext else OFF)
            log.info("person_reported", lat=lat_deg, lon=lon_deg, confidence=confidence,
                     sigma_m=sigma_m, track=track_id, sent=sent)  # fmt: skip
        else:  # another target's text went out just now; the marking need not wait for it
            self.stats.rate_limited += 1
            sent, skipped = False, RATE_LIMITED
        marked = None
        if mark and self.config.mark != "none" and key not in self._marked:
            if mark_now:
                marked = await self._mark(key, lat_deg, lon_deg, alt_m)
            elif key not in self._pending and not self._marks.full():
                self._pending.add(key)
                self._marks.put_nowait((key, lat_deg, lon_deg, alt_m))
        return ReportOutcome(sent, text, skipped, marked)

    async def report_unlocated(
        self,
        confidence: float,
        track_id: int,
        *,
        drone: tuple[float, float] | None,
        alt_m: float | None = None,
        reason: str = "",
    ) -> ReportOutcome:
        """STATUSTEXT a person confirmed without a fix (`unlocated_text`: the drone's position
        and the reason), rate-limited and at the severities of `report_person`; nothing to
        mark."""
        text = unlocated_text(confidence, drone=drone, track_id=track_id, alt_m=alt_m,
                              reason=reason)  # fmt: skip
        if not (self._limiter.ready(track_id) and self._global.ready(ANY_TARGET)):
            self.stats.rate_limited += 1
            return ReportOutcome(False, text, skipped=RATE_LIMITED)
        sent = await self._report_text(track_id, text)
        log.info("person_reported", unlocated=True, reason=reason, drone=drone,
                 confidence=confidence, track=track_id, sent=sent)  # fmt: skip
        skipped = None if sent else (self.stats.last_error if self.settings.statustext else OFF)
        return ReportOutcome(sent, text, skipped)

    async def _report_text(self, key: Hashable, text: str) -> bool:
        """The person's STATUSTEXT, both limits taken: WARNING for a target's first that goes
        out, NOTICE after (``severity``, ``update_severity``)."""
        self._limiter.take(key)
        self._global.take(ANY_TARGET)
        first = key not in self._reported
        level = self.config.severity if first else self.config.update_severity
        sent = self.settings.statustext and await self.send_text(text, level)
        if sent and first:
            self._reported[key] = None
            if len(self._reported) > MAX_REMEMBERED:
                del self._reported[next(iter(self._reported))]
        return sent

    async def run_marks(self) -> None:
        """Mark the queued targets one at a time, and clear the ROI when due, for as long as
        the service runs."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._clear_roi_when_due(), name="mavlink roi clear")
            while True:
                key, lat, lon, alt_m = await self._marks.get()
                try:
                    await self._mark(key, lat, lon, alt_m)
                finally:
                    self._pending.discard(key)

    def _refusal(self) -> tuple[str, str] | None:
        """(reason, detail) when the marking may not act now."""
        if not self.settings.mark:
            return "switch_off", "the operator's switch SARD_MARK is 0"
        rc = self._rc_refusal()
        if rc is not None:
            return "rc_switch", rc
        if self.hub.armed is not True:
            return "disarmed", "the vehicle is not armed"
        mode = self.hub.state().flight_mode
        if mode not in self.config.mark_modes:
            return "mode", f"flight mode {mode} is not in mark_modes"
        return None

    def _rc_refusal(self) -> str | None:
        channel = self.config.rc_switch
        if channel is None:
            return None
        return rc_refusal(self.hub.rc, channel, self.config.mark_rc_min_pwm, self._clock())

    async def _clear_roi_when_due(self) -> None:
        """``mark_roi_clear_s`` after the last ROI, or at once when the operator switches
        marking off (``SARD_MARK`` 0 or the RC switch low, looked at every `SWITCH_POLL_S`
        while an ROI is set)."""
        while True:
            due = self._roi_clear_at
            if due is not None and (not self.settings.mark or self._rc_refusal() is not None):
                due = self._clock()
            wait = None if due is None else min(due - self._clock(), SWITCH_POLL_S)
            if wait is None or wait > 0:
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(wait):
                        await self._roi_set.wait()
                self._roi_set.clear()
                continue
            self._roi_clear_at = None
            async with self._mark_lock:
                try:
                    outcome = await clear_roi(self.hub, self._get_plugins().direct)
                except LinkDown as err:
                    outcome = MarkOutcome("roi", False, str(err))
            if outcome.ok:
                log.info("roi_cleared", detail=outcome.detail)
            else:
                log.warning("roi_clear_failed", detail=outcome.detail)

    async def _mark(self, key: Hashable, lat: float, lon: float, alt_m: float) -> MarkOutcome:
        async with self._mark_lock:  # mission transfers must never overlap
            if key in self._marked:
                return MarkOutcome(self.config.mark, True, "already marked")
            refused = self._refusal()
            if refused is not None:
                outcome = MarkOutcome(self.config.mark, False, refused[1], reason=refused[0])
                if (key, refused[0]) not in self._refusals:
                    self._refusals.add((key, refused[0]))
                    self.stats.marks_refused += 1
                    self._on_mark(outcome)
                    log.info("target_mark_refused", reason=refused[0], detail=refused[1],
                             track=key)  # fmt: skip
                return outcome
            outcome = await self._do_mark(lat, lon, alt_m)
            self._on_mark(outcome)
            if outcome.ok:
                self._marked.add(key)
                self.stats.marks_ok += 1
                log.info("target_marked", mode=outcome.mode, detail=outcome.detail, track=key)
            elif outcome.reason is not None:
                self.stats.marks_refused += 1
                log.warning("target_mark_aborted", mode=outcome.mode, reason=outcome.reason,
                            detail=outcome.detail, track=key)  # fmt: skip
            else:
                self.stats.marks_failed += 1
                log.warning(
                    "target_mark_failed", mode=outcome.mode, detail=outcome.detail, track=key
                )
        if not self.settings.statustext:
            return outcome
        label = f"trk {key}" if not isinstance(key, tuple) else "fix"
        if outcome.ok:
            await self.send_text(f"SAR MARK {outcome.mode} ok {label}: {outcome.detail}", "notice")
        else:
            await self.send_text(
                f"SAR MARK {outcome.mode} FAILED {label}: {outcome.detail}", "warning"
            )
        return outcome

    async def _do_mark(self, lat: float, lon: float, alt_m: float) -> MarkOutcome:
        cfg = self.config
        try:
            plugins = self._get_plugins()
        except LinkDown as err:
            return MarkOutcome(cfg.mark, False, str(err))
        if cfg.mark == "waypoint":
            return await mark_waypoint(
                self.hub, plugins.mission, plugins.direct, (lat, lon, alt_m),
                height_m=cfg.waypoint_height_m, hold_s=cfg.waypoint_hold_s,
            )  # fmt: skip
        outcome = await mark_roi(self.hub, plugins.direct, lat, lon, alt_m)
        if outcome.ok and cfg.mark_roi_clear_s > 0:
            self._roi_clear_at = self._clock() + cfg.mark_roi_clear_s
            self._roi_set.set()
        return outcome
