"""`AlertService`: once-per-session alerts, the durable outbox and the webhook sender loop.

The daemon calls `raise_alert` for each newly confirmed person and runs `run` as the named
task "alert sender" of its TaskGroup. The flow of one alert:

1. suppressed?  — the session already alerted (or, under ``per_target``, this track did):
   the person goes to the session log only and `raise_alert` returns None;
2. build        — nearest place (offline), annotated JPEG, payload, the exact body bytes
   (`payload.build_alert` on the build executor: CPU and file work off the event loop);
3. commit       — alert row + the session's "alerted" mark in ONE transaction (outbox
   executor: the single thread that owns the SQLite connection);
4. files        — ``<state>/alerts/<id>.json`` and ``.jpg`` for the operator;
5. send         — the sender loop signs and POSTs it, retrying until a verdict.

This class composes the two halves and holds the flow: `durable.DurableOutbox` (the outbox
thread, what the disk refused, the degraded state) and `delivery.SenderLoop` (when and how
each alert is sent). Storage trouble (disk full, I/O errors) never escapes: the service reports
itself degraded in `state()`, keeps the alert in memory and still sends it, and writes it down
once the disk recovers. Detection is never blocked on the outbox.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import random
import time
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Self

import structlog
from pydantic import SecretStr

from sard.alerts import payload as pl
from sard.alerts.clock import warn_if_unset
from sard.alerts.delivery import SenderLoop
from sard.alerts.durable import DurableOutbox, StoreDown, run_in
from sard.alerts.geocode import Geocoder, NoGeocoder, OfflineGeocoder
from sard.alerts.outbox import AlertRow, AlertState
from sard.alerts.payload import Sighting
from sard.alerts.sender import Signer, redact_url, webhook_signer
from sard.alerts.session import Session, SessionKind, new_id
from sard.config.alerts import AlertsConfig

__all__ = ["AlertService", "AlertsState", "Sighting", "undelivered"]

log = structlog.get_logger("sard.alerts")


@dataclass(frozen=True, slots=True)
class AlertsState:
    """For health and metrics. ``degraded`` is None when the outbox is fully durable."""

    queued: int
    delivered: int
    failed: int
    local: int
    endpoint_disabled: str | None
    degraded: str | None
    volatile: int
    """Alerts held in memory only (not yet written because the disk failed)."""
    last_error: str | None
    rejecting: str | None = None
    """The receiver's last refusal (alert id: reason) since the last delivery; the alert is
    still queued and retried."""
    undelivered: str | None = None
    """The oldest alert the webhook has not taken although it should have by now (see
    `UNDELIVERED_AFTER_S`, `UNDELIVERED_AFTER_ATTEMPTS`): its id, age, attempts and last
    status. None while every queued alert is young and has failed fewer times."""


UNDELIVERED_AFTER_S = 30.0
"""A queued alert older than this is *undelivered* (health degraded). On loopback an alert is
delivered in 0.1–0.2 s (docs/alerts.md) and a receiver 10 s away still answers well within it;
30 s is the retries of a webhook down, not a slow one."""
UNDELIVERED_AFTER_ATTEMPTS = 3
"""…or one that failed this many attempts (at the default 1 s initial backoff, ~3 s of a
receiver that refuses or is down); a single failure is a blip the next retry clears."""


def undelivered(rows: list[AlertRow], now: float) -> str | None:
    """The health line for the oldest queued alert past either threshold, or None.

    ``now`` is wall-clock seconds, as ``AlertRow.created_at``.
    """
    late = [
        r
        for r in rows
        if r.state == "queued"
        and (now - r.created_at >= UNDELIVERED_AFTER_S or r.attempts >= UNDELIVERED_AFTER_ATTEMPTS)
    ]
    if not late:
        return None
    row = min(late, key=lambda r: r.created_at)
    last = f"HTTP {row.last_status}" if row.last_status is not None else "no response"
    why = f" ({row.last_error})" if row.last_error else ""
    return (
        f"alert {row.id} undelivered for {max(0.0, now - row.created_at):.0f} s after "
        f"{row.attempts} attempt(s); last: {last}{why}"
    )


class AlertService:
    """Sessions' alerts, durably queued and delivered. Use ``async with`` or open/aclose."""

    def __init__(
        self,
        config: AlertsConfig,
        state_dir: Path,
        *,
        secret: SecretStr | None = None,
        geocoder: Geocoder | None = None,
        wall_clock: Callable[[], float] = time.time,
        monotonic: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        rand: Callable[[], float] = random.random,
        store_retry_s: float = 5.0,
        max_page_count: int | None = None,
    ) -> None:
        self.config = config
        self.state_dir = state_dir
        self._url = str(config.webhook_url) if config.webhook_url is not None else None
        self._signer: Signer | None = None
        if self._url is not None:
            self._signer = webhook_signer(secret)
        self._geocoder: Geocoder = (
            geocoder
            if geocoder is not None
            else OfflineGeocoder()
            if config.geocode
            else NoGeocoder()
        )
        self._wall = wall_clock
        self._build_pool = ThreadPoolExecutor(1, thread_name_prefix="sard-alert-build")
        self._outbox = DurableOutbox(
            state_dir,
            url=self._url,
            policy=config.policy,
            files_pool=self._build_pool,
            monotonic=monotonic,
            max_page_count=max_page_count,
        )
        self._sender = SenderLoop(
            config,
            self._outbox,
            url=self._url,
            signer=self._signer,
            wall_clock=wall_clock,
            monotonic=monotonic,
            sleep=sleep,
            rand=rand,
            store_retry_s=store_retry_s,
        )
        self._closed = False

    def __repr__(self) -> str:
        url = redact_url(self._url) if self._url else None
        return f"AlertService(url={url!r}, state_dir={str(self.state_dir)!r})"

    # -- lifecycle ---------------------------------------------------------------------------

    async def open(self) -> Self:
        """Open (or create) the outbox and load undelivered alerts; never fails on the disk."""
        if self._url is not None:
            await asyncio.to_thread(warn_if_unset)  # reads /run and adjtimex: off the loop
        await self._outbox.open()
        if self._outbox.store is not None and isinstance(self._geocoder, OfflineGeocoder):
            # Warm the GeoNames index (~1 s) in the background, off the loop.
            self._build_pool.submit(self._geocoder.load)
        return self

    async def aclose(self) -> None:
        """Close the database and stop the executors (waits for work already submitted)."""
        if self._closed:
            return
        self._closed = True
        await self._outbox.close()
        # Drain the build pool (a no-op queued behind any work, e.g. the geocoder warm-up),
        # then join its thread off the loop.
        await run_in(self._build_pool, lambda: None)
        await asyncio.to_thread(self._build_pool.shutdown, wait=True)

    async def __aenter__(self) -> Self:
        return await self.open()

    async def __aexit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.aclose()

    async def run(self) -> None:
        """The sender loop (a long-lived task; cancel it to stop — rows stay queued)."""
        await self._sender.run()

    def state(self) -> AlertsState:
        """Counts and conditions for `/healthz` and `/metrics`."""
        items, counts = self._outbox.items.values(), self._outbox.counts
        return AlertsState(
            queued=sum(1 for it in items if it.row.state == "queued"),
            delivered=counts.delivered,
            failed=counts.failed,
            local=counts.local,
            endpoint_disabled=self._outbox.endpoint_disabled,
            degraded=self._outbox.degraded(),
            volatile=sum(1 for it in items if not it.durable),
            last_error=self._sender.last_error,
            rejecting=self._sender.rejecting,
            undelivered=undelivered([it.row for it in items], self._wall()),
        )

    async def enable_endpoint(self) -> None:
        """Re-enable an endpoint a 410 disabled (the operator fixed the receiver)."""
        await self._sender.enable_endpoint()

    # -- sessions ----------------------------------------------------------------------------

    async def open_session(self) -> Session | None:
        """The session a previous run left open (feed it to `SessionTracker(resume=...)`)."""
        try:
            return await self._outbox.db(lambda s: s.open_session(), write=False)
        except StoreDown:
            return None

    async def record_session(self, session: Session) -> None:
        """Persist a session's start or end (best effort: a full disk only degrades)."""
        with contextlib.suppress(StoreDown):
            await self._outbox.db(lambda s: s.save_session(session))

    # -- raising -----------------------------------------------------------------------------

    async def raise_alert(
        self,
        session_id: str,
        seen: Sighting,
        *,
        session_kind: SessionKind = "armed",
        session_started_at: float | None = None,
    ) -> str | None:
        """Alert for a newly confirmed person; its id, or None when the session already alerted.

        The alert is durable when this returns, unless `state().degraded` says the disk
        failed (then it is held in memory and still sent).
        """
        fix, track_id, where = seen.fix, seen.track_id, seen.where
        if fix is not None and not pl.valid_position(fix.lat, fix.lon):
            log.error("alert_invalid_fix", session=session_id, track=track_id, lat=fix.lat,
                      lon=fix.lon)  # fmt: skip
            return None
        if await self._outbox.suppressed(session_id, track_id):
            await self._log_person(session_id, seen, None)
            return None

        alert_id = new_id("alert", self._wall())
        cfg = self.config
        payload, jpeg = await run_in(
            self._build_pool,
            lambda: pl.build_alert(
                alert_id,
                session_id,
                seen,
                place=None if where is None else self._geocoder.nearest(*where),
                max_width=cfg.image_max_px,
                jpeg_quality=cfg.jpeg_quality,
            ),
        )
        # The exact bytes signed and sent on every attempt (base64/multipart per config).
        body, content_type = await run_in(
            self._build_pool, lambda: pl.encode_body(payload, jpeg, cfg.image)
        )
        state: AlertState = "queued" if self._url is not None else "local"
        row = AlertRow(alert_id, session_id, track_id, self._wall(), content_type, body, state)
        started = session_started_at if session_started_at is not None else seen.detected_at
        durable, inserted = await self._outbox.commit(
            row, Session(session_id, session_kind, started)
        )
        if not inserted:  # lost a race with a concurrent raise for the same session
            await self._log_person(session_id, seen, None)
            return None
        place, fixed = payload["nearest_place"], payload["fix"] or {}
        log.warning(
            "alert_raised",
            alert=alert_id,
            session=session_id,
            track=track_id,
            lat=fixed.get("lat"),
            lon=fixed.get("lon"),
            sigma_m=fixed.get("sigma_m"),
            no_fix_reason=payload["no_fix_reason"],
            confidence=payload["confidence"],
            seen_at=payload["timestamp"],
            drone=payload["drone"],
            model=payload["model"],
            place=place["description"] if place else None,
            osm=(payload["links"] or {}).get("osm"),
            durable=durable,
            webhook=self._url is not None,
        )
        await self._log_person(session_id, seen, alert_id)
        await self._outbox.files.write(alert_id, payload, jpeg)
        return alert_id

    async def _log_person(self, session_id: str, seen: Sighting, alert_id: str | None) -> None:
        """The session log's line; a person not located is logged at the drone's position with
        an unbounded sigma (and not in the database where that is unknown too)."""
        fix, where = seen.fix, seen.where
        sigma = fix.sigma_m if fix is not None else math.inf
        if alert_id is None:
            log.info(
                "person_logged",
                session=session_id,
                track=seen.track_id,
                lat=None if where is None else round(where[0], 7),
                lon=None if where is None else round(where[1], 7),
                sigma_m=round(sigma, 2),
                no_fix_reason=seen.no_fix_reason if fix is None else None,
            )
        if where is None:
            return
        with contextlib.suppress(StoreDown):
            await self._outbox.db(
                lambda s: s.log_person(
                    session_id=session_id,
                    t=seen.detected_at,
                    track_id=seen.track_id,
                    lat=where[0],
                    lon=where[1],
                    sigma_m=sigma,
                    confidence=seen.confidence,
                    alert_id=alert_id,
                )
            )
