"""`sard run`: the whole daemon as one `asyncio.TaskGroup` of named tasks.

Read `Service.run` top to bottom and you have read the pipeline:

    camera ──latest frame──▶ detect (executor) ──▶ track + geolocate ──▶ mavlink out (STATUSTEXT…)
                                                          └──first confirmed person──▶ alerts

Stages hand work on through small bounded queues; when a stage falls behind, the oldest item
is dropped and counted, never queued without bound. I/O components restart themselves (the
camera reader reconnects with backoff, MAVSDK resumes its subscriptions, the alert sender
retries); a programming error ends the group, and `run` reports every task's exception with
the task's name. SIGTERM/SIGINT/SIGHUP call `stop` (`sard.service.signals`), and the service
is down within ``service.stop_timeout_s``.
"""

from __future__ import annotations

import asyncio
import functools
import time
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass, field
from typing import Any

import structlog
from structlog.contextvars import bound_contextvars

from sard.alerts.state import resolve_state_dir
from sard.camera import FrameReader, open_source, opened
from sard.config import SardConfig
from sard.config.detect import DetectConfig
from sard.detect.detector import Detector
from sard.geo.engine import Geolocator
from sard.health import Check, HealthReport, Metrics, Notifier, measure_loop_lag, serve_health
from sard.health.addr import advertised
from sard.health.notify import watchdog_on_progress
from sard.mavlink.presence import Presence
from sard.service.accounting import FrameAccounting
from sard.service.centre import CentreCrossCheck
from sard.service.health import (
    daemon_health,
    geometry_health,
    mav_state,
    warn_on_check,
    warn_on_mount_mismatch,
)
from sard.service.inference import STUCK_INFERENCE_S, Inference
from sard.service.lock import held as lock_held
from sard.service.lock import keep as keep_lock
from sard.service.pipeline import CameraPose, Detected, DroneAt, FrameOutcome, FrameProcessor
from sard.service.poses import camera_pose
from sard.service.reports import AlertSink, PersonReport, PersonSink, Reporter
from sard.service.selfcal import SelfCalibration
from sard.service.supervise import StopRequested, TaskFailed, first_failure, supervised
from sard.service.terrain import TerrainCrossCheck
from sard.telemetry.buffer import PoseUnavailable
from sard.telemetry.camera_proto import zoomed_hfov_deg
from sard.telemetry.hub import TelemetryHub
from sard.track import preload_solver

log = structlog.get_logger("sard.service")

QUEUE_DEPTH = 4
"""Items a stage may hold back before the oldest is dropped (frames are worth more fresh)."""


def telemetry_hub(cfg: SardConfig) -> TelemetryHub:
    """The daemon's hub: the link's settings, and what the rest of the config asks of it: the
    gimbal's stream only with a gimbal mount, TERRAIN_REPORT with a DEM (its cross-check),
    RC_CHANNELS with an RC marking switch that can act."""
    rc = cfg.mavlink.rc_switch is not None
    return TelemetryHub(cfg.telemetry, mount=cfg.camera.mount, terrain=bool(cfg.geo.dem), rc=rc)


@dataclass
class _Progress:
    frames_processed: int = 0
    persons: int = 0
    """Tracks confirmed so far (NAMED_VALUE_INT ``SARD_PERS``)."""
    first_frame: bool = False
    model: str = ""
    started: float = field(default_factory=time.monotonic)


def _put_latest(queue: asyncio.Queue[Any], item: Any, on_drop: Callable[[], None]) -> None:
    """Put without waiting; when full, drop the oldest item (and count it)."""
    while queue.full():
        queue.get_nowait()
        on_drop()
    queue.put_nowait(item)


class Service:
    """The daemon. Construct with a validated config; `run` until `stop`."""

    def __init__(
        self,
        config: SardConfig,
        *,
        reporter_factory: Callable[[TelemetryHub, Metrics], Reporter] | None = None,
        alerts_factory: Callable[[TelemetryHub, Metrics], AlertSink] | None = None,
        sinks_factory: Callable[[TelemetryHub, Metrics], Sequence[PersonSink]] | None = None,
        camera_factory: Callable[[], FrameReader] | None = None,
        detector_factory: Callable[[DetectConfig], Detector] | None = None,
        notifier: Notifier | None = None,
        stuck_inference_s: float = STUCK_INFERENCE_S,
    ) -> None:
        self.config = config
        self.metrics = Metrics()
        self.notifier = notifier or Notifier()
        self._reporter_factory = reporter_factory
        self._alerts_factory = alerts_factory
        self._sinks_factory = sinks_factory
        self._camera_factory = camera_factory or (
            lambda: open_source(config.camera, announced=self._announced_uri)
        )
        self._detector_factory = detector_factory or (
            lambda d: Detector.from_config(
                d, kind=config.camera.kind, frame_size=(config.camera.width, config.camera.height)
            )
        )
        self._stuck_inference_s = stuck_inference_s
        self._stop = asyncio.Event()
        self._ready = asyncio.Event()
        self._progress = _Progress()
        self._hub: TelemetryHub | None = None
        self._camera: FrameReader | None = None
        self._inference: Inference | None = None
        self._alerts: AlertSink | None = None
        self._sinks: tuple[PersonSink, ...] = ()
        self._detector: Detector | None = None
        self._stop_reason = "requested"
        self.reporter: Reporter | None = None
        self.processor: FrameProcessor | None = None
        """The per-frame core of the running service (its tracker holds the tracks)."""
        self.health_port: int | None = None
        self._accounting = FrameAccounting(self.metrics)
        self.selfcal = SelfCalibration(config, self.metrics)
        self.terrain = TerrainCrossCheck(config.geo.terrain_check_m)  # TERRAIN_REPORT vs DEM
        self.centre = CentreCrossCheck(config.camera.centre_check_m)  # the camera's own centre
        self.outcomes: asyncio.Queue[FrameOutcome] | None = None
        """Optional tap for tests and the demo: every frame's outcome, newest kept."""

    @property
    def threshold(self) -> float:
        """The loaded detector's score threshold (its operating point: `sard.detect.operating`),
        where a ground station's ``SARD_THRESH`` starts; `detect.conf` until it is loaded."""
        return self.config.detect.conf if self._detector is None else self._detector.settings.conf

    @property
    def model(self) -> str:
        """The loaded model's `Detector.label` (what alerts name); empty until it is loaded."""
        return "" if self._detector is None else self._detector.label

    def stop(self, reason: str = "requested") -> None:
        """Ask for a graceful stop (safe to call from a signal handler); ``reason`` is logged
        (`run_until_signalled` passes the signal's name)."""
        if not self._stop.is_set():
            self._stop_reason = reason
            log.info("stop_requested", reason=reason)
        self._stop.set()

    async def stopped(self) -> None:
        """Until a stop was asked for."""
        await self._stop.wait()

    # ------------------------------------------------------------------ the pipeline
    async def run(self) -> None:
        cfg = self.config
        loop = asyncio.get_running_loop()
        detector = await loop.run_in_executor(None, self._detector_factory, cfg.detect)
        self._detector = detector
        self._progress.model = (
            f"{detector.path.name} ({detector.manifest.head}, {detector.input_size} px)"
        )
        # [geo] dem opens files: off the event loop.
        processor = (
            await asyncio.to_thread(FrameProcessor, cfg) if cfg.geo.dem else FrameProcessor(cfg)
        )
        self.processor = processor
        detected: asyncio.Queue[Detected] = asyncio.Queue(QUEUE_DEPTH)
        confirmed: asyncio.Queue[PersonReport] = asyncio.Queue(64)
        hub = telemetry_hub(cfg)
        self._hub = hub
        self.metrics.watch_link(hub.state)
        state_dir = resolve_state_dir(cfg.service.state_dir)
        async with (
            lock_held(state_dir) as lock,
            opened(self._camera_factory) as camera,
            Inference(
                detector, self._stuck_inference_s, self.metrics.detector_restarts.inc
            ) as executor,
            serve_health(self.health, self.metrics, cfg.health.host, cfg.health.port) as port,
            advertised(state_dir, cfg.health.host, port),  # for `sard health` without --config
        ):
            self._camera, self.health_port, self._inference = camera, port, executor
            reporter = self._reporter_factory(hub, self.metrics) if self._reporter_factory else None
            self.reporter = reporter
            alerts = self._alerts_factory(hub, self.metrics) if self._alerts_factory else None
            self._alerts = alerts
            sinks = tuple(self._sinks_factory(hub, self.metrics)) if self._sinks_factory else ()
            self._sinks = sinks
            log.info("service_started", health_port=port, camera=cfg.camera.source,
                     link=cfg.telemetry.connect)  # fmt: skip
            tasks: dict[str, Coroutine[Any, Any, None]] = {
                "telemetry": hub.run(),
                "camera": self._watch_camera(camera),
                "detect": self._detect(camera, hub, processor, executor, detected),
                "track+geolocate": self._track(processor, detected, confirmed, alerts),
                "mavlink out": self._mavlink_out(confirmed, reporter),
                **self.selfcal.tasks(processor),
                "terrain check": self.terrain.run(hub, processor.geolocator.dem),
                "centre check": self.centre.run(hub, lambda: processor.geolocator),
                "mavlink presence": self._presence(hub).run(),
                **({"mavlink marks": reporter.run()} if reporter is not None else {}),
                **({"alert sender": alerts.run()} if alerts is not None else {}),
                **{sink.name: sink.run() for sink in sinks},
                "systemd notifier": self._notify(),
                "systemd watchdog": self._watchdog(),
                "loop lag": measure_loop_lag(self.metrics.loop_lag.observe),
                "mount check": warn_on_mount_mismatch(cfg.camera.mount, hub.state),
                "geometry check": warn_on_check(self._geometry, "camera_geometry_mismatch"),
                "state lock": keep_lock(lock),
                "stop": self._until_stopped(),
            }
            failed: ExceptionGroup[TaskFailed] | None = None
            try:
                async with asyncio.TaskGroup() as tg:
                    for name, coro in tasks.items():
                        tg.create_task(supervised(name, coro), name=name)
            except* StopRequested:
                log.info("service_stopping", reason=self._stop_reason)
            except* TaskFailed as group:
                failed = group  # raised below: Python < 3.11.4 wraps a raise in here in a group
            finally:
                self.notifier.stopping()
            if failed is not None:
                raise first_failure(failed) from failed

    async def _watch_camera(self, camera: FrameReader) -> None:
        """Camera state into metrics, and one log line per online/offline change."""
        online: bool | None = None
        refused = 0
        while True:
            state = camera.state()
            self.metrics.camera_online.set(1 if state.online else 0)
            if state.frames_refused > refused:  # far larger than configured (reader doc)
                self.metrics.frames_dropped.labels(stage="camera_size").inc(
                    state.frames_refused - refused
                )
                refused = state.frames_refused
            if state.online != online:
                online = state.online
                log.info("camera_online" if online else "camera_offline", reason=state.reason,
                         restarts=state.restarts)  # fmt: skip
            await asyncio.sleep(0.5)

    async def _detect(
        self,
        camera: FrameReader,
        hub: TelemetryHub,
        processor: FrameProcessor,
        executor: Inference,
        out: asyncio.Queue[Detected],
    ) -> None:
        """Latest frame → its pose at capture time → detections (in the executor)."""
        seq = 0
        cfg = self.config
        tiling = "" if self._detector is None else self._detector.settings.tiling
        warned = False
        while True:
            frame = await camera.latest(after_seq=seq, timeout=1.0)
            if frame is None:
                continue
            if seq and frame.seq > seq + 1:
                self.metrics.frames_dropped.labels(stage="camera").inc(frame.seq - seq - 1)
            seq = frame.seq
            self.metrics.frames.inc()
            self._progress.first_frame = True
            exposed = frame.t_capture - cfg.camera.latency_s  # arrival → exposure
            geolocator = processor.geolocator  # read per frame: self-calibration may replace it
            pose, refusal, drone = self._pose(hub, geolocator, exposed)
            base_hfov = float(geolocator.intrinsics.hfov_deg[0])
            zoom = (
                hub.camera.geometry.zoom_at(exposed, base_hfov) if cfg.camera.follow_zoom else 1.0
            )
            if pose is None and not warned and tiling == "auto":
                warned = True  # once a run: sard_detect_frames_total{decision="auto-no-gsd"} counts
                log.warning("detect_auto_tiling_without_altitude", reason=refusal,
                            action="one full-frame pass a frame until there is a pose")  # fmt: skip
            with bound_contextvars(frame=frame.seq):  # on the stuck/slow detector's lines
                result = await executor.detect(
                    frame.image, alt_m=pose.alt_m if pose else None,
                    hfov_deg=zoomed_hfov_deg(base_hfov, zoom),
                    conf=None if self.reporter is None else self.reporter.score_threshold(),
                )  # fmt: skip
            if result is None:
                self.metrics.frames_dropped.labels(stage="detector").inc()
                continue
            self.metrics.detected(result)
            _put_latest(out, Detected(frame, pose, refusal, drone, result, zoom),
                        self.metrics.frames_dropped.labels(stage="track").inc)  # fmt: skip

    def _pose(
        self, hub: TelemetryHub, geolocator: Geolocator, t: float
    ) -> tuple[CameraPose | None, str | None, DroneAt | None]:
        """The camera pose at ``t``, or why there is none (stale, no GPS fix, NaN…) and where
        the vehicle was, where its position is known (a person seen then is reported so)."""
        try:
            pose = camera_pose(hub.pose_at(t), geolocator)
        except PoseUnavailable as err:
            try:
                at, heading = hub.position_at(t)
            except PoseUnavailable:
                return None, str(err), None
            return (
                None,
                str(err),
                DroneAt(at.lat_deg, at.lon_deg, at.alt_rel_m, at.alt_amsl_m, heading),
            )
        return pose, None, None

    async def _track(
        self,
        processor: FrameProcessor,
        inbox: asyncio.Queue[Detected],
        confirmed: asyncio.Queue[PersonReport],
        alerts: AlertSink | None,
    ) -> None:
        """Detections + pose → fixes → tracks; a newly confirmed person → messages and alert."""
        # the solver for a contest of several people (~0.4 s to import): on a thread while the
        # first frame is detected, never on the loop mid-flight, and off the path to READY
        await asyncio.to_thread(preload_solver)
        while True:
            d = await inbox.get()
            frame, pose, refusal, drone, result, zoom = (
                d.frame,
                d.pose,
                d.refusal,
                d.drone,
                d.result,
                d.zoom,
            )
            process = functools.partial(
                processor.process, frame.t_capture, width=frame.width, height=frame.height,
                detections=result.detections, pose=pose, refusal=refusal, zoom=zoom,
            )  # fmt: skip
            # A DEM's windows are read from disk: off the event loop.
            dem = processor.geolocator.dem is not None
            outcome = await asyncio.to_thread(process) if dem else process()
            self._progress.frames_processed += 1
            self._progress.persons += self._accounting.count(outcome, processor)
            self.selfcal.add(outcome, processor, frame.width, frame.height)
            if self.outcomes is not None:
                _put_latest(
                    self.outcomes,
                    outcome,
                    self.metrics.reports_dropped.labels(queue="outcomes").inc,
                )
            # Every confirmed person seen in this frame goes out, located or not: STATUSTEXT is
            # rate-limited per track downstream, the alert is raised once per session.
            for track in outcome.update.hit:
                if not track.confirmed:
                    continue
                person = PersonReport(track, track.position, frame, outcome, pose,
                                      track.median_score, drone)  # fmt: skip
                if person.where is None:
                    person = self._accounting.unlocated(person)
                with bound_contextvars(track=track.track_id):  # on every line the alert logs
                    _put_latest(confirmed, person, self._report_dropped)
                    for sink in self._sinks:  # each queues it (bounded): no await here
                        sink.offer(person)
                    if alerts is not None:
                        await alerts.raise_alert(person)

    def _report_dropped(self) -> None:
        """The MAVLink side fell 64 updates behind: the oldest goes, counted and said (the
        person's alert does not depend on this queue; a later update repeats the fix)."""
        self.metrics.reports_dropped.labels(queue="mavlink").inc()
        log.warning("person_report_dropped", queue="mavlink", hint="autopilot link behind")

    async def _mavlink_out(
        self, confirmed: asyncio.Queue[PersonReport], reporter: Reporter | None
    ) -> None:
        """Every confirmed person goes to the autopilot and ground station."""
        while True:
            person = await confirmed.get()
            if reporter is None:
                continue
            try:
                with bound_contextvars(track=person.track.track_id):
                    reported = await reporter.report(person)
            except asyncio.CancelledError:
                # stopped mid-send: MAVSDK may still put it on the wire, so neither sent nor lost
                self.metrics.statustext_reports.labels(outcome="interrupted").inc()
                raise
            # what reached the autopilot, not every report (143 counted, 15 received)
            self.metrics.statustext_reports.labels(outcome=reported).inc()
            if reported == "sent":
                self.metrics.statustext.inc()

    async def _notify(self) -> None:
        """READY=1 once link, first frame and model are up; then a STATUS= line every 5 s."""
        ready = False
        while True:
            link = self._hub is not None and self._hub.connected
            if not ready and link and self._progress.first_frame and self._detector is not None:
                ready = True
                self._ready.set()
                self.notifier.ready(self._status_line())
                log.info("service_ready")
            elif ready:
                self.notifier.status(self._status_line())
            # before READY a short poll: the time from a restart to READY is what systemd,
            # and the drone, wait for
            await asyncio.sleep(0.1 if not ready else 5.0)

    def _presence(self, hub: TelemetryHub) -> Presence:
        """Heartbeat status, ONBOARD_COMPUTER_STATUS and NAMED_VALUEs (`sard.mavlink.presence`)."""
        return Presence(
            hub, self.config.mavlink,
            status=lambda: mav_state(self.health(), ready=self._ready.is_set()),
            persons=lambda: self._progress.persons,
            frames=lambda: self._progress.frames_processed,
        )  # fmt: skip

    async def _watchdog(self) -> None:
        """WATCHDOG=1 only after READY=1, and only while frames are being processed."""
        await self._ready.wait()
        await watchdog_on_progress(self.notifier, lambda: self._progress.frames_processed)

    async def _until_stopped(self) -> None:
        await self._stop.wait()
        raise StopRequested

    # ------------------------------------------------------------------ health
    def _status_line(self) -> str:
        report = self.health()
        problems = "; ".join(report.problems()) or "all checks ok"
        return f"{self._progress.frames_processed} frames, {problems}"

    def health(self) -> HealthReport:
        """Every check of the running daemon (`sard.service.health` says what each means)."""
        return daemon_health(
            model=None if self._detector is None else self._progress.model,
            slow=None if self._inference is None else self._inference.slow,
            camera=None if self._camera is None else self._camera.state(),
            link=None if self._hub is None else self._hub.state(),
            staleness_s=self.config.telemetry.staleness_s,
            alerts=[
                *(() if self._alerts is None else self._alerts.checks()),
                *(c for sink in self._sinks for c in sink.checks()),
            ],
            mount=self.config.camera.mount,
            geometry=self._geometry(),
            disagreeing={} if self.processor is None else self.processor.disagreeing,
            self_calibration=self.selfcal.status(),
            terrain=self.terrain.check(),
            centre=self.centre.check(),
        )

    def _geometry(self) -> Check | None:
        hub = self._hub
        return geometry_health(None if hub is None else hub.camera.geometry, self.config.camera)

    def _announced_uri(self) -> str | None:
        """``camera.source = "mavlink"``: the stream URI the camera announced (reader thread)."""
        return None if self._hub is None else self._hub.camera.geometry.stream_uri
