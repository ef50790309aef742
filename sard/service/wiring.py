"""Wiring the message stages into the daemon: MAVLink reports and webhook alerts with sessions.

`build_service` is what `sard run` starts. The adapters here translate the pipeline's
`PersonReport` into the plain values `sard.mavlink` and `sard.alerts` take, and own the
session rule: a session starts when the vehicle arms (or at start-up if the autopilot never
reports an armed state) and ends at disarm; a person confirmed outside a session still goes
out as STATUSTEXT and into the log, but raises no webhook alert.
"""

from __future__ import annotations

import asyncio
import math
from collections import Counter, deque
from collections.abc import Callable

import numpy as np
import structlog
from pydantic import SecretStr
from structlog.contextvars import bound_contextvars

from sard.alerts.gate import Reason
from sard.alerts.service import AlertService
from sard.alerts.session import Session, SessionTracker
from sard.alerts.state import resolve_state_dir
from sard.camera import FrameReader
from sard.config import SardConfig, read_secret
from sard.config.detect import DetectConfig
from sard.config.geo import GeoConfig
from sard.detect.detector import Detector
from sard.health import Check, Metrics, Notifier
from sard.mavlink import MarkOutcome, MavlinkOut
from sard.mavlink.out import OFF as STATUSTEXT_OFF
from sard.mavlink.out import RATE_LIMITED
from sard.mavlink.params import ParamService, RuntimeSettings
from sard.service.daemon import Service
from sard.service.inference import STUCK_INFERENCE_S
from sard.service.launch import LaunchGuard
from sard.service.mqtt import mqtt_sinks
from sard.service.reports import PersonReport, PersonSink, Reported
from sard.service.sessionlog import SessionLog
from sard.service.sightings import sighting_of
from sard.service.tak import tak_sinks
from sard.telemetry.hub import TelemetryHub
from sard.track import GroundPoint

log = structlog.get_logger("sard.service")

ARMING_GRACE_S = 5.0
"""After the link is up, wait this long for an armed state before assuming none is reported."""
UNLOCATED_ALERT_AFTER_S = 5.0
"""A person without a fix is reported (STATUSTEXT "position unknown", the alert with no fix)
only once tracked this long (from its first frame) without one: a pose missing for a moment
(the gimbal's first samples after a restart mid-flight) must neither spend the session's alert
on no fix seconds before a fix nor put a "position unknown" before the ground station's first
real fix; a pose that stays missing is reported after it, never dropped."""


class MavlinkReporter:
    """A confirmed person → STATUSTEXT (rate-limited per track) and the configured marking.

    The launch gate applies to the marking (a waypoint at the pilot is the alert's mistake
    again); the STATUSTEXT still goes out, unchanged, for everyone the camera confirms: the
    ground station sees sard working on the ground, and a text costs nothing the search needs.
    """

    def __init__(
        self,
        hub: TelemetryHub,
        config: SardConfig,
        guard: LaunchGuard,
        metrics: Metrics | None = None,
        *,
        threshold: float | None = None,
    ) -> None:
        self._hub = hub
        self._geo = config.geo
        self.settings = RuntimeSettings(  # the detector's threshold in force, else detect.conf
            mark=config.mavlink.mark_enabled, statustext=True,
            threshold=config.detect.conf if threshold is None else threshold,
        )  # fmt: skip
        self._metrics = metrics or Metrics()
        self._out = MavlinkOut(hub, config.mavlink, settings=self.settings, on_mark=self._counted)
        self.params = ParamService(
            hub,
            self.settings,
            on_refused=lambda name: self._metrics.params_refused.labels(param=name).inc(),
        )
        self._guard = guard
        self.sent: deque[tuple[str, float]] = deque(maxlen=1000)
        """(text, capture time of the frame it reports) of recent STATUSTEXTs, for latency."""

    async def report(self, person: PersonReport) -> Reported:
        where = person.where
        if unlocated_too_soon(person):  # a fix may come in a moment: no "position unknown" yet
            return "awaiting_fix"
        if where is None:  # confirmed, not located: the drone's position and why
            drone = person.drone
            outcome = await self._out.report_unlocated(
                person.confidence, person.track.track_id,
                drone=None if drone is None else (drone.lat_deg, drone.lon_deg),
                alt_m=None if drone is None else drone.alt_rel_m,
                reason=person.no_fix_reason or "",
            )  # fmt: skip
        else:
            home = self._hub.state().home
            outcome = await self._out.report_person(
                where.lat_deg, where.lon_deg, person.confidence, where.sigma_m,
                person.track.track_id,
                alt_m=ground_alt_above_home(self._geo, None if home is None else home[2]),
                mark_now=False, mark=self._guard.check(where) is None,
            )  # fmt: skip
        if outcome.sent:
            self.sent.append((outcome.text, person.frame.t_capture))
            return "sent"
        if outcome.skipped == RATE_LIMITED:
            return "rate_limited"
        return "off" if outcome.skipped == STATUSTEXT_OFF else "failed"

    def score_threshold(self) -> float:
        """The detector's score threshold in force (the operator's ``SARD_THRESH``)."""
        return self.settings.threshold

    async def run(self) -> None:
        """The ROI/waypoint marking, apart from the STATUSTEXTs (a mission upload is slow), and
        the parameters a ground station sets."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._out.run_marks(), name="mavlink marks")
            tg.create_task(self.params.run(), name="mavlink params")

    def _counted(self, outcome: MarkOutcome) -> None:
        if outcome.ok:
            self._metrics.marks.labels(outcome="ok").inc()
        elif outcome.reason == "mission_changed":
            self._metrics.marks.labels(outcome="aborted").inc()
            self._metrics.marks_refused.labels(reason=outcome.reason).inc()
        elif outcome.reason is not None:
            self._metrics.marks_refused.labels(reason=outcome.reason).inc()
        else:
            self._metrics.marks.labels(outcome="failed").inc()


def ground_alt_above_home(geo: GeoConfig, home_amsl_m: float | None) -> float:
    """The target's ground, in metres above home: where geolocation put the ground. The
    ``relative`` datum puts it at home's height (0); ``amsl`` at ``ground_elevation_m``, which
    needs home's AMSL altitude (none yet: 0, as the relative datum)."""
    if geo.datum == "amsl" and home_amsl_m is not None and math.isfinite(home_amsl_m):
        return geo.ground_elevation_m - home_amsl_m
    return 0.0


class SessionAlerts:
    """Sessions from the armed state, and the once-per-session webhook alert.

    A person the launch gate withholds (`sard.service.launch`) raises nothing, is not marked
    as handed over, and is judged again on its next report.
    """

    def __init__(
        self,
        hub: TelemetryHub,
        metrics: Metrics,
        config: SardConfig,
        secret: SecretStr | None = None,
        guard: LaunchGuard | None = None,
        *,
        model: str,
    ) -> None:
        self._hub = hub
        self.guard = guard or LaunchGuard(hub, config.alerts)
        self._metrics = metrics
        self._cfg = config
        state_dir = resolve_state_dir(config.service.state_dir)
        self.service = AlertService(config.alerts, state_dir, secret=secret)
        self._sessions = SessionTracker(resume_s=config.alerts.session_resume_s)
        self._model = model
        """The loaded detector's `Detector.label`: the payload's ``model``."""
        self._reported = {"delivered": 0, "failed": 0}
        self._withheld: Counter[Reason] = Counter()
        """Withheld counts already exported to the metric."""
        self._seen: set[tuple[str, int]] = set()
        """(session, track) pairs already handed to the alert service."""

    @property
    def session(self) -> Session | None:
        """The current session (open, or the one that just ended); None before the first."""
        return self._sessions.current

    @property
    def session_id(self) -> str | None:
        """The open session's id (None outside one): what the person channels name."""
        session = self._sessions.current
        return session.id if session is not None and session.open else None

    async def run(self) -> None:
        """The durable sender, the session watcher and the alert metrics, together."""
        async with self.service:
            self._sessions = SessionTracker(
                resume=await self.service.open_session(), resume_s=self._cfg.alerts.session_resume_s
            )
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self.service.run(), name="alert sender")
                tg.create_task(self._watch_sessions(), name="sessions")
                tg.create_task(self._export_metrics(), name="alert metrics")
                tg.create_task(self.guard.run(), name="launch site")

    async def _watch_sessions(self) -> None:
        await self._hub.wait_connected(None)
        changes = aiter(self._hub.armed_changes())
        try:
            async with asyncio.timeout(ARMING_GRACE_S):
                armed = await anext(changes)
        except TimeoutError:
            session = self._sessions.start_without_arming()
            await self.service.record_session(session)
            log.info("session_without_arming", session=session.id)
            return
        while True:
            changed = self._sessions.armed() if armed else self._sessions.disarmed()
            if changed is not None:
                await self.service.record_session(changed)
            armed = await anext(changes)

    async def _export_metrics(self) -> None:
        while True:
            state = self.service.state()
            for key, total in (("delivered", state.delivered), ("failed", state.failed)):
                if total > self._reported[key]:
                    self._metrics.alerts.labels(state=key).inc(total - self._reported[key])
                    self._reported[key] = total
            for reason, count in self.guard.counts.items():
                if count > self._withheld[reason]:
                    self._metrics.alerts_withheld.labels(reason=reason).inc(
                        count - self._withheld[reason]
                    )
                    self._withheld[reason] = count
            await asyncio.sleep(1.0)

    async def raise_alert(self, person: PersonReport) -> str | None:
        session = self._sessions.current
        where = person.where
        track_id = person.track.track_id
        if session is None or not session.open:
            return None
        if (session.id, track_id) in self._seen or unlocated_too_soon(person):
            return None
        if self.guard.judge(track_id, where or _at_drone(person)) is not None:
            return None
        self._seen.add((session.id, track_id))
        sighting = sighting_of(person, self._cfg, self._model)
        with bound_contextvars(session=session.id):  # on every line the alert logs
            alert_id = await self.service.raise_alert(
                session.id,
                sighting,
                session_kind=session.kind,
                session_started_at=session.started_at,
            )
        if alert_id is not None:  # (its one canonical line, `alert_raised`, is the service's)
            self._metrics.alerts.labels(state="queued").inc()
        return alert_id

    def checks(self) -> list[Check]:
        state = self.service.state()
        out = [self.guard.health()]
        if state.degraded:
            out.append(Check.degraded("outbox", state.degraded))
        else:
            out.append(Check.ok("outbox", f"{state.queued} queued, {state.delivered} delivered"))
        if state.endpoint_disabled:
            out.append(Check.degraded("webhook", f"endpoint disabled: {state.endpoint_disabled}"))
        elif state.rejecting:
            out.append(
                Check.degraded(
                    "webhook",
                    f"receiver rejecting {state.rejecting}; {state.queued} alert(s) kept "
                    "queued, retried with backoff",
                )
            )
        elif state.undelivered:  # down or unreachable past the thresholds of sard.alerts
            out.append(Check.degraded("webhook", state.undelivered))
        elif state.failed:
            out.append(
                Check.degraded("webhook", f"{state.failed} alert(s) refused: {state.last_error}")
            )
        return out


def unlocated_too_soon(person: PersonReport) -> bool:
    """A person without a fix tracked for less than `UNLOCATED_ALERT_AFTER_S`: a fix may come."""
    tracked_s = person.frame.t_capture - person.track.first_seen
    return person.where is None and tracked_s < UNLOCATED_ALERT_AFTER_S


def _at_drone(person: PersonReport) -> GroundPoint:
    """The launch gate's point for a person without a fix: the drone's position, exactly
    (sigma 0: ``near_home`` when the drone itself is within the exclusion radius), NaN where
    even that is unknown (then only the in-air and height gates apply)."""
    drone = person.drone
    lat, lon = (math.nan, math.nan) if drone is None else (drone.lat_deg, drone.lon_deg)
    return GroundPoint(lat, lon, np.zeros((2, 2)), 0.0)


class _Guards:
    """One `LaunchGuard` per hub: the reporter and the alerts judge with the same take-off
    point (each factory is handed the hub the service made)."""

    def __init__(self, config: SardConfig) -> None:
        self._config = config
        self._last: tuple[TelemetryHub, LaunchGuard] | None = None

    def of(self, hub: TelemetryHub) -> LaunchGuard:
        if self._last is None or self._last[0] is not hub:
            self._last = (hub, LaunchGuard(hub, self._config.alerts))
        return self._last[1]


def build_service(
    config: SardConfig,
    *,
    secret: SecretStr | None = None,
    camera_factory: Callable[[], FrameReader] | None = None,
    detector_factory: Callable[[DetectConfig], Detector] | None = None,
    notifier: Notifier | None = None,
    stuck_inference_s: float = STUCK_INFERENCE_S,
) -> Service:
    """The daemon `sard run` starts: every stage, MAVLink reports and webhook alerts.

    ``secret`` overrides the webhook secret from the environment/credentials (the demo makes
    one up); ``camera_factory`` replaces the configured camera (the demo's scene camera);
    ``detector_factory``, ``notifier`` and ``stuck_inference_s`` are for fault injection.
    """
    guards = _Guards(config)
    made: list[SessionAlerts] = []

    def alerts(hub: TelemetryHub, metrics: Metrics) -> SessionAlerts:
        # called by `Service.run` once the detector is loaded: the alerts name that model
        made.append(
            SessionAlerts(hub, metrics, config, secret, guards.of(hub), model=service.model)
        )
        return made[-1]

    def session_id() -> str | None:
        return made[-1].session_id if made else None

    def sinks(hub: TelemetryHub, metrics: Metrics) -> list[PersonSink]:
        # after `alerts` (`Service.run`): the session log follows the alerts' sessions, the
        # person channels name its session; TAK and MQTT are off unless their section enables
        # them
        session_alerts = made[-1]
        state_dir = resolve_state_dir(config.service.state_dir)
        return [
            SessionLog(state_dir, hub, lambda: session_alerts.session, model=service.model),
            *tak_sinks(config, hub, metrics, model=service.model),
            *mqtt_sinks(config, hub, metrics, model=lambda: service.model,
                        session_id=session_id, password=mqtt_password),
        ]  # fmt: skip

    mqtt_password = read_secret("mqtt_password") if config.mqtt.enabled else None

    service = Service(
        config,
        reporter_factory=lambda hub, metrics: MavlinkReporter(
            hub, config, guards.of(hub), metrics, threshold=service.threshold
        ),
        alerts_factory=alerts,
        sinks_factory=sinks,
        camera_factory=camera_factory,
        detector_factory=detector_factory,
        notifier=notifier,
        stuck_inference_s=stuck_inference_s,
    )
    return service
