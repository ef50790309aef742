"""The MQTT publisher: the vehicle's retained status, and the durable queue drained in order.

Topics (docs/integrations.md): ``sard/<vehicle>/status`` (retained JSON, ``online`` on every
connect, ``offline`` set by the broker's last will when the connection is lost and published
by sard itself on a clean stop), ``sard/<vehicle>/person`` and ``sard/<vehicle>/snapshot``
(from the queue, QoS 1). A message leaves the queue only once the broker acknowledged it
(PUBACK), one at a time, so after an outage they arrive in order, none lost (one in flight
when the link broke may arrive twice: deduplicate on ``alert_id``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import random
import ssl
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import aiomqtt
import structlog
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties
from pydantic import SecretStr

from sard import __version__
from sard.alerts.durable import StoreDown
from sard.alerts.payload import utc_iso
from sard.config.mqtt import MqttConfig
from sard.mqtt.queue import Message, MqttQueue

log = structlog.get_logger("sard.mqtt")


def still_running() -> None:
    """Re-raise a cancellation an aiomqtt round trip swallowed: on Python 3.11 an
    `asyncio.wait_for` whose future completes as the task is cancelled returns the result and
    drops the cancellation, and a stop then never ends (seen: `sard fleet` ignoring SIGTERM)."""
    task = asyncio.current_task()
    if task is not None and task.cancelling():
        raise asyncio.CancelledError


GOODBYE_S = 2.0
"""How long a stop waits for the broker to acknowledge the DISCONNECT (a stop that waited
the client's 10 s timeout used to be taken for a lost broker and reconnect)."""

STORE_RETRY_S = 5.0
"""A queue that cannot be read (disk trouble) is tried again this often."""


def topic(vehicle: str, leaf: str) -> str:
    """``sard/<vehicle>/<leaf>``."""
    return f"sard/{vehicle}/{leaf}"


def status_payload(vehicle: str, state: str, now: float | None) -> bytes:
    """The retained status document (``timestamp`` null in the will: it is written at connect
    time and said by the broker later)."""
    doc = {
        "vehicle": vehicle,
        "state": state,
        "timestamp": None if now is None else utc_iso(now),
        "producer": {"name": "sard", "version": __version__},
    }
    return json.dumps(doc, separators=(",", ":")).encode()


def _properties(content_type: str, alert_id: str | None = None) -> Properties:
    props = Properties(PacketTypes.PUBLISH)  # type: ignore[no-untyped-call]
    props.ContentType = content_type
    if alert_id is not None:
        props.UserProperty = [("alert_id", alert_id)]
    return props


@dataclass(frozen=True, slots=True)
class PublisherState:
    """For `/healthz` and metrics."""

    connected: bool
    since: float | None
    """Monotonic time of the last connect or disconnect (None: never tried yet)."""
    last_error: str | None
    published: int


class Publisher:
    """Connects (and reconnects, with capped backoff) and drains the queue; `run` forever."""

    def __init__(
        self,
        config: MqttConfig,
        queue: MqttQueue,
        *,
        password: SecretStr | None = None,
        on_published: Callable[[str], None] = lambda _leaf: None,
    ) -> None:
        self.config = config
        self.queue = queue
        self._password = password
        self._on_published = on_published
        self.wakeup = asyncio.Event()
        """Set when something was queued."""
        self._connected = False
        self._since: float | None = None
        self._last_error: str | None = None
        self._published = 0
        self._acked: set[int] = set()
        """Rows the broker acknowledged that the disk has not deleted yet: never resent."""

    def state(self) -> PublisherState:
        return PublisherState(self._connected, self._since, self._last_error, self._published)

    async def run(self, vehicle: str) -> None:
        cfg = self.config
        tls = await asyncio.to_thread(self._tls_context) if cfg.tls else None  # reads CA files
        status = topic(vehicle, "status")
        will = aiomqtt.Will(status, status_payload(vehicle, "offline", None), qos=1, retain=True)
        backoff = 1.0
        while True:
            client = aiomqtt.Client(
                cfg.host,
                cfg.port,
                username=cfg.username,
                password=None if self._password is None else self._password.get_secret_value(),
                identifier=cfg.client_id or f"sard-{vehicle}",
                protocol=aiomqtt.ProtocolVersion.V5,
                will=will,
                keepalive=cfg.keepalive_s,
                tls_context=tls,
                timeout=10.0,
            )
            try:
                async with client:
                    self._set_connected(True, None)
                    backoff = 1.0
                    await client.publish(
                        status, status_payload(vehicle, "online", time.time()), qos=1,
                        retain=True, properties=_properties("application/json"),
                    )  # fmt: skip
                    try:
                        await self._drain(client)
                    except asyncio.CancelledError:
                        self._say_offline(client, vehicle)
                        client.timeout = GOODBYE_S  # a stop waits this long for the broker
                        raise
            except aiomqtt.MqttError as err:
                task = asyncio.current_task()
                if task is not None and task.cancelling():
                    # the goodbye timed out during a stop: stop, never reconnect
                    raise asyncio.CancelledError from err
                self._set_connected(False, str(err))
            delay = min(cfg.retry_max_s, backoff) * (0.5 + random.random() / 2)
            backoff = min(cfg.retry_max_s, backoff * 2)
            await asyncio.sleep(delay)

    def _tls_context(self) -> ssl.SSLContext:
        return ssl.create_default_context(cafile=self.config.ca_file)

    def _say_offline(self, client: aiomqtt.Client, vehicle: str) -> None:
        """A clean stop: ``offline`` (the broker sends no will after a DISCONNECT). Handed to
        paho without waiting for its PUBACK: it goes out before the DISCONNECT that leaving
        ``async with`` sends, and a stop never waits on a broker that does not answer (an
        awaited publish here once held a stop for 120 s)."""
        payload = status_payload(vehicle, "offline", time.time())
        info = client._client.publish(  # paho's own call: queued in order, no await
            topic(vehicle, "status"), payload, qos=1, retain=True,
            properties=_properties("application/json"),
        )  # fmt: skip
        log.info("mqtt_offline_published", vehicle=vehicle, rc=info.rc)

    async def _drain(self, client: aiomqtt.Client) -> None:
        while True:
            still_running()
            self.wakeup.clear()
            try:
                batch = await self.queue.head()
            except StoreDown:
                await asyncio.sleep(STORE_RETRY_S)
                continue
            if not batch:
                await _until(self.wakeup, client)
                continue
            for message in batch:
                if message.id in self._acked:  # delivered; its delete failed: try again
                    with contextlib.suppress(StoreDown):
                        await self.queue.delivered(message)
                        self._acked.discard(message.id)
                    continue
                await self._publish(client, message)
            if all(m.id in self._acked for m in batch):
                await asyncio.sleep(STORE_RETRY_S)  # only undeletable rows left: the disk

    async def _publish(self, client: aiomqtt.Client, message: Message) -> None:
        leaf = message.topic.rsplit("/", 1)[-1]
        kind = "image/jpeg" if leaf == "snapshot" else "application/json"
        await client.publish(
            message.topic, message.payload, qos=1,
            properties=_properties(kind, message.alert_id),
        )  # fmt: skip
        still_running()
        self._published += 1
        self._on_published(leaf)
        try:
            await self.queue.delivered(message)
        except StoreDown:
            if message.id is not None:
                self._acked.add(message.id)

    def _set_connected(self, connected: bool, error: str | None) -> None:
        cfg = self.config
        if connected != self._connected or self._since is None:
            self._since = time.monotonic()
            if connected:
                log.info("mqtt_connected", broker=f"{cfg.host}:{cfg.port}")
            else:
                log.warning("mqtt_disconnected", broker=f"{cfg.host}:{cfg.port}", error=error,
                            queued=self.queue.queued)  # fmt: skip
        self._connected = connected
        self._last_error = error


async def _until(wakeup: asyncio.Event, client: aiomqtt.Client) -> None:
    """Until ``wakeup`` is set, or `aiomqtt.MqttError` when the connection is lost meanwhile:
    an idle publisher notices a broker gone (health) without waiting for its next message."""
    lost: asyncio.Future[None] = client._disconnected  # aiomqtt's own "connection lost"
    waiter: asyncio.Future[object] = asyncio.ensure_future(wakeup.wait())
    watch: set[asyncio.Future[Any]] = {waiter, lost}
    try:
        await asyncio.wait(watch, return_when=asyncio.FIRST_COMPLETED)
    finally:
        waiter.cancel()
    if lost.done():
        error = None if lost.cancelled() else lost.exception()
        raise aiomqtt.MqttError(f"connection lost: {error}" if error else "connection lost")
