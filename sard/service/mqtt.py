"""`MqttSink`: every confirmed-person update to the fleet's broker (a `PersonSink`).

``offer`` (the tracking stage, no await) applies the per-track rates (``person_interval_s``,
``snapshot_interval_s``) and keeps the update in a bounded list of its own; the sink's task
builds the messages (the webhook's JSON without the image, `sard.alerts.payload`; the annotated
JPEG, off the loop), writes them to the durable queue (`sard.mqtt.queue`) and the publisher
(`sard.mqtt.publisher`) sends them. The vehicle's topic level is ``mqtt.vehicle_id``, else
``sysid-<N>`` from the autopilot's MAVLink system id (unique in a fleet: a ground station
already needs one id per vehicle), known once the link is up.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import structlog
from prometheus_client import Counter, Gauge
from pydantic import SecretStr

from sard.alerts.durable import StoreDown
from sard.alerts.payload import Sighting, build_alert, encode_body
from sard.alerts.session import new_id
from sard.alerts.state import resolve_state_dir
from sard.config import SardConfig
from sard.health import Check, Metrics
from sard.mqtt.publisher import Publisher, topic
from sard.mqtt.queue import Message, MqttQueue
from sard.service.reports import PersonReport
from sard.service.sightings import sighting_of
from sard.telemetry.hub import TelemetryHub

log = structlog.get_logger("sard.mqtt")

PENDING = 64
"""Updates held between `offer` and the queue; beyond, the oldest is dropped and counted."""
RATE_TRACKS = 4096
"""Tracks whose last message time is kept (a very long flight: the table is cleared)."""


@dataclass(frozen=True, slots=True)
class _Update:
    sighting: Sighting
    session_id: str
    snapshot: bool


class MqttSink:
    """The `PersonSink` ``mqtt``: see the module docstring."""

    name = "mqtt"

    def __init__(
        self,
        config: SardConfig,
        hub: TelemetryHub,
        metrics: Metrics,
        *,
        model: Callable[[], str],
        session_id: Callable[[], str | None] = lambda: None,
        password: SecretStr | None = None,
    ) -> None:
        self._cfg = config
        self._mqtt = config.mqtt
        self._hub = hub
        self._model = model
        self._session_id = session_id
        self._run_session = new_id("ses", time.time())
        """The session id of updates outside an armed session (this run's)."""
        self.vehicle: str | None = config.mqtt.vehicle_id
        self.queue = MqttQueue(
            resolve_state_dir(config.service.state_dir), max_queued=config.mqtt.max_queued
        )
        r = metrics.registry
        self._messages = Counter(
            "sard_mqtt_messages",
            "MQTT messages acknowledged by the broker, by topic (person, snapshot).",
            ["topic"],
            registry=r,
        )
        self._dropped = Counter(
            "sard_mqtt_dropped",
            "MQTT person updates dropped, by where: pending (the sink behind), queue (over "
            "mqtt.max_queued while the broker was down), disk (held while the disk refused "
            "them).",
            ["where"],
            registry=r,
        )
        self._connected = Gauge("sard_mqtt_connected", "1 while the broker is connected.",
                                registry=r)  # fmt: skip
        self._queued = Gauge("sard_mqtt_queued", "MQTT messages waiting for the broker.",
                             registry=r)  # fmt: skip
        self.publisher = Publisher(
            config.mqtt,
            self.queue,
            password=password,
            on_published=lambda leaf: self._messages.labels(topic=leaf).inc(),
        )
        self._pending: deque[_Update] = deque()
        self._wakeup = asyncio.Event()
        self._last_person: dict[int, float] = {}
        self._last_snapshot: dict[int, float] = {}
        self._trimmed = 0

    def offer(self, person: PersonReport) -> None:
        """Queue one update (rate-limited per track); never blocks."""
        track, t = person.track.track_id, person.frame.t_capture
        if t - self._last_person.get(track, -1e18) < self._mqtt.person_interval_s:
            return
        snapshot = t - self._last_snapshot.get(track, -1e18) >= self._mqtt.snapshot_interval_s
        for table in (self._last_person, self._last_snapshot):
            if len(table) >= RATE_TRACKS:
                table.clear()
        self._last_person[track] = t
        if snapshot:
            self._last_snapshot[track] = t
        sighting = sighting_of(person, self._cfg, self._model(), with_frame=snapshot)
        session = self._session_id() or self._run_session
        if len(self._pending) >= PENDING:
            self._pending.popleft()
            self._dropped.labels(where="pending").inc()
        self._pending.append(_Update(sighting, session, snapshot))
        self._wakeup.set()

    async def run(self) -> None:
        """The vehicle's id, then the queue's writer and the publisher, together."""
        await self.queue.open()
        try:
            if self.vehicle is None:
                await self._hub.wait_connected(None)
                system_id = await self._hub.call(self._hub.system.get_system_id)
                self.vehicle = f"sysid-{int(system_id)}"
                log.info("mqtt_vehicle_named", vehicle=self.vehicle, source="autopilot")
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self.publisher.run(self.vehicle), name="mqtt publisher")
                tg.create_task(self._feed(self.vehicle), name="mqtt queue")
                tg.create_task(self._export(), name="mqtt metrics")
        finally:
            await self.queue.close()

    async def _feed(self, vehicle: str) -> None:
        """Pending updates → messages → the durable queue (held in memory while the disk
        refuses them)."""
        held: list[Message] = []
        cfg = self._cfg.alerts
        while True:
            if not held:
                await self._wakeup.wait()
            self._wakeup.clear()
            while self._pending:
                update = self._pending.popleft()
                held += await asyncio.to_thread(
                    _messages, vehicle, update, cfg.image_max_px, cfg.jpeg_quality
                )
            try:
                await self.queue.add(held)
            except StoreDown:  # the disk refuses: held in memory, bounded, tried again
                if len(held) > 4 * PENDING:
                    self._dropped.labels(where="disk").inc(len(held) - 4 * PENDING)
                    held = held[-4 * PENDING :]
                await asyncio.sleep(5.0)
                continue
            held = []
            self.publisher.wakeup.set()

    async def _export(self) -> None:
        while True:
            state = self.publisher.state()
            self._connected.set(1 if state.connected else 0)
            self._queued.set(self.queue.queued)
            if self.queue.trimmed > self._trimmed:
                self._dropped.labels(where="queue").inc(self.queue.trimmed - self._trimmed)
                self._trimmed = self.queue.trimmed
            await asyncio.sleep(1.0)

    def checks(self) -> list[Check]:
        """``mqtt``: degraded while the broker is down (for how long, how much is queued) or
        the queue's disk fails."""
        cfg, state, queue = self._mqtt, self.publisher.state(), self.queue
        broker = f"{cfg.host}:{cfg.port}"
        queued = f"{queue.queued} queued"
        if queue.oldest_at is not None:
            queued += f", oldest {max(0.0, time.time() - queue.oldest_at):.0f} s"
        if queue.degraded is not None:
            return [Check.degraded("mqtt", f"queue: {queue.degraded}; {queued}")]
        if self.vehicle is None:
            return [Check.degraded("mqtt", "waiting for the autopilot's system id (or set "
                                           "mqtt.vehicle_id)")]  # fmt: skip
        if state.since is None:
            return [Check.ok("mqtt", f"connecting to {broker}")]
        age = time.monotonic() - state.since
        if not state.connected:
            return [Check.degraded("mqtt", f"broker {broker} down for {age:.0f} s "
                                           f"({state.last_error}); {queued}")]  # fmt: skip
        return [Check.ok("mqtt", f"connected to {broker} as {self.vehicle}; {queued}, "
                                 f"{state.published} published")]  # fmt: skip


def _messages(vehicle: str, update: _Update, max_px: int, quality: int) -> list[Message]:
    """The person message (JSON, image null) and, when due, its snapshot (the JPEG)."""
    alert_id = new_id("alert", time.time())
    payload, jpeg = build_alert(alert_id, update.session_id, update.sighting, place=None,
                                max_width=max_px, jpeg_quality=quality)  # fmt: skip
    body, _ = encode_body(payload, None, "none")
    now = time.time()
    out = [Message(topic(vehicle, "person"), body, now, alert_id)]
    if jpeg is not None:
        out.append(Message(topic(vehicle, "snapshot"), jpeg, now, alert_id))
    return out


def mqtt_sinks(
    config: SardConfig,
    hub: TelemetryHub,
    metrics: Metrics,
    *,
    model: Callable[[], str],
    session_id: Callable[[], str | None],
    password: SecretStr | None,
) -> list[MqttSink]:
    """The sink when ``mqtt.enabled``, else none."""
    if not config.mqtt.enabled:
        return []
    return [MqttSink(config, hub, metrics, model=model, session_id=session_id, password=password)]
