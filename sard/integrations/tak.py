"""The CoT sender: events to ATAK's SA multicast group, a UDP peer, or a TAK server (TCP/TLS).

What it holds while the server is away is bounded: the newest event per marker (a person's
update replaces its previous one, not queued behind it), at most ``[tak] queue_size`` markers,
the oldest marker's event dropped and counted past that. It reconnects with the camera
reader's backoff (`RestartPolicy`) and, on each (re)connection, sends every marker's latest
event again, so a TAK server that restarted mid-search has every person back. pytak opens the
transports and writes the events; its TLS context is built off the event loop (it reads files).
"""

from __future__ import annotations

import asyncio
import os
import secrets
import ssl
import time
import warnings
from collections import OrderedDict
from collections.abc import Callable
from configparser import ConfigParser, SectionProxy
from typing import Any, Literal
from urllib.parse import urlsplit

import pytak
import structlog
from pytak.asyncio_dgram import TransportClosed
from pytak.client_functions import get_ssl_ctx

from sard.alerts.payload import DronePose
from sard.camera.reader import RestartPolicy
from sard.config.tak import TakConfig
from sard.health import Check, Metrics
from sard.integrations.cot import Person, drone_event, drone_uid, person_event, person_uid

log = structlog.get_logger("sard.integrations")

Kind = Literal["person", "drone"]
CONNECT_TIMEOUT_S = 10.0
"""A TAK server that does not answer within this is unreachable (retried with backoff)."""
_RATE_MEMORY = 4096
"""Tracks whose last event time is kept for ``person_interval_s`` (then forgotten at once)."""


class _Lost(Exception):
    """The server closed the connection."""


class CotSender:
    """Cursor-on-Target out: `offer_person` (never blocks), `run` (a service task), `checks`.

    ``drone`` is asked every ``drone_interval_s`` where the drone is (None: unknown or stale,
    nothing sent).
    """

    def __init__(
        self,
        config: TakConfig,
        metrics: Metrics,
        *,
        drone: Callable[[], DronePose | None],
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self._metrics = metrics
        self._drone = drone
        self._clock = clock
        self.run_id = secrets.token_hex(3)
        """In each person's ``uid``: a restarted daemon's track 1 is a new marker."""
        self._pending: OrderedDict[str, tuple[Kind, bytes]] = OrderedDict()
        self._latest: OrderedDict[str, tuple[Kind, bytes]] = OrderedDict()
        """Every marker's newest event, sent again on each (re)connection (bounded alike)."""
        self._wake = asyncio.Event()
        self._last_person: dict[int, float] = {}
        self._connected = False
        self._reason: str | None = None
        """Why the last connection failed or ended; None while connected or before trying."""
        self.sent = 0

    # ------------------------------------------------------------------ in
    def offer_person(self, person: Person) -> None:
        """Queue the person's event unless its track had one within ``person_interval_s``."""
        now = self._clock()
        last = self._last_person.get(person.track_id)
        if last is not None and now - last < self.config.person_interval_s:
            return
        if len(self._last_person) >= _RATE_MEMORY:
            self._last_person.clear()
        self._last_person[person.track_id] = now
        cfg = self.config
        try:
            data = person_event(
                person, callsign=cfg.callsign, run=self.run_id, cot_type=cfg.person_type,
                stale_s=cfg.stale_s,
            )  # fmt: skip
        except ValueError as err:  # a fix that is not a position: nothing to mark
            log.warning("cot_person_refused", track=person.track_id, error=str(err))
            return
        self._put(person_uid(cfg.callsign, self.run_id, person.track_id), "person", data)

    def _put(self, uid: str, kind: Kind, data: bytes) -> None:
        for held in (self._pending, self._latest):
            if uid in held:
                del held[uid]  # superseded by the newer event: not a loss
            elif len(held) >= self.config.queue_size:
                held.popitem(last=False)
                if held is self._pending:
                    self._metrics.cot_dropped.inc()
            held[uid] = (kind, data)
        self._wake.set()

    # ------------------------------------------------------------------ out
    async def run(self) -> None:
        """The drone's reports and the connection, for as long as the service runs."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._report_drone(), name="tak drone")
            tg.create_task(self._connection(), name="tak connection")

    async def _report_drone(self) -> None:
        cfg = self.config
        while True:
            pose = self._drone()
            if pose is not None:
                try:
                    data = drone_event(pose, callsign=cfg.callsign, cot_type=cfg.drone_type,
                                       interval_s=cfg.drone_interval_s)  # fmt: skip
                except ValueError:
                    pass  # no valid position yet
                else:
                    self._put(drone_uid(cfg.callsign), "drone", data)
            await asyncio.sleep(cfg.drone_interval_s)

    async def _connection(self) -> None:
        cfg = self.config
        policy = RestartPolicy(cfg.retry_interval_s, cfg.retry_max_s)
        while True:
            try:
                async with asyncio.timeout(CONNECT_TIMEOUT_S):
                    reader, writer = await self._open()
            except (OSError, SyntaxError, ValueError) as err:  # pytak: SyntaxError for TLS files
                self._down(f"cannot connect: {_why(err)}")
            else:
                await self._session(reader, writer)
            await asyncio.sleep(policy.next_delay(self._clock()))

    async def _open(self) -> tuple[Any, Any]:
        section = self._section()
        if self.config.scheme != "tls":
            return await pytak.protocol_factory(section)  # type: ignore[no-any-return]
        ctx = await asyncio.to_thread(_ssl_context, section)  # reads the PEM files
        parts = urlsplit(self.config.url)
        return await asyncio.open_connection(parts.hostname, parts.port, ssl=ctx)

    async def _session(self, reader: Any, writer: Any) -> None:
        self._connected, self._reason = True, None
        log.info("tak_connected", url=self.config.url, markers=len(self._latest))
        for uid, event in self._latest.items():  # the server may have lost them: all again
            if uid not in self._pending:
                self._pending[uid] = event
        tx = pytak.TXWorker(asyncio.Queue(), self._section(), writer)
        try:
            async with asyncio.TaskGroup() as tg:
                if hasattr(reader, "read"):  # a stream: TAK servers send SA; drained, and EOF
                    tg.create_task(_until_closed(reader), name="tak eof")
                tg.create_task(self._send(tx), name="tak send")
        except* (OSError, TransportClosed, _Lost) as group:
            self._down(_why(group.exceptions[0]))
        finally:
            self._connected = False
            writer.close()

    async def _send(self, tx: pytak.TXWorker) -> None:
        while True:
            if not self._pending:
                self._wake.clear()
                await self._wake.wait()
                continue
            uid, (kind, data) = self._pending.popitem(last=False)
            try:
                await tx.send_data(data)
            except (OSError, TransportClosed):
                if uid not in self._pending:  # kept for the next connection (unless newer)
                    self._pending[uid] = (kind, data)
                    self._pending.move_to_end(uid, last=False)
                raise
            self.sent += 1
            self._metrics.cot_events.labels(kind=kind).inc()

    def _down(self, reason: str) -> None:
        if reason != self._reason:
            log.warning("tak_unreachable", url=self.config.url, reason=reason,
                        queued=len(self._pending))  # fmt: skip
        self._connected, self._reason = False, reason

    def _section(self) -> SectionProxy:
        """pytak's configuration: its keys, from ``[tak]``."""
        cfg = self.config
        url = cfg.url.replace("udp+wo://", "udp://", 1).replace("udp://", "udp+wo://", 1)
        values = {
            "COT_URL": url,
            "PYTAK_MULTICAST_LOCAL_ADDR": cfg.multicast_interface or "0.0.0.0",
            "PYTAK_MULTICAST_TTL": str(cfg.multicast_ttl),
            "TAK_PROTO": "0",  # XML: what every TAK client and server reads
        }
        if cfg.scheme == "tls":
            values |= {
                "PYTAK_TLS_CLIENT_CERT": cfg.tls_client_cert or "",
                "PYTAK_TLS_CLIENT_KEY": cfg.tls_client_key or "",
                **({"PYTAK_TLS_CLIENT_CAFILE": cfg.tls_ca_file} if cfg.tls_ca_file else {}),
                **({} if cfg.tls_verify else {"PYTAK_TLS_DONT_VERIFY": "1"}),
            }
        parser = ConfigParser(interpolation=None)
        parser.optionxform = str  # type: ignore[assignment,method-assign]  # keys as pytak spells them
        parser["sard"] = values
        return parser["sard"]

    # ------------------------------------------------------------------ health
    def checks(self) -> list[Check]:
        url, queued = self.config.url, len(self._pending)
        if self._reason is not None:
            return [Check.degraded("tak", f"{url} unreachable: {self._reason}; {queued} "
                                          "event(s) kept, retrying with backoff")]  # fmt: skip
        if not self._connected:
            return [Check.ok("tak", f"connecting to {url}")]
        return [Check.ok("tak", f"{url}: {self.sent} event(s) sent, {queued} queued")]


async def _until_closed(reader: asyncio.StreamReader) -> None:
    while await reader.read(65536):
        pass  # what other TAK clients report: not sard's business
    raise _Lost("the server closed the connection")


def _ssl_context(section: SectionProxy) -> ssl.SSLContext:
    with warnings.catch_warnings():  # pytak warns for tls_verify = false: said in the docs
        warnings.simplefilter("ignore")
        return get_ssl_ctx(section)  # type: ignore[no-any-return]


def _why(err: BaseException) -> str:
    """One line: the system's words for an errno ("Connection refused"), else the error's."""
    if isinstance(err, OSError) and err.errno is not None and not isinstance(err, ssl.SSLError):
        return os.strerror(err.errno)
    return str(err) or type(err).__name__
