"""`SenderLoop`: the task "alert sender" — sign and POST the queued alerts, one at a time.

Each turn of the loop first catches up with the disk (`DurableOutbox.verify_storage` and
`persist_pending`), then sends the alert due first, oldest first on a tie, or waits: for the
next due time, for new work (`DurableOutbox.wakeup`), and at least every `STORAGE_CHECK_S`.
What one attempt means (signing, redirects, the verdict) is `sard.alerts.sender`'s; this module
decides when: backoff with jitter per alert, ``Retry-After`` for the whole endpoint, a 2xx
pulling the alerts that backed off while the endpoint was down, a 410 disabling it.

Time is injected (``monotonic`` and ``sleep`` for the due times, ``wall_clock`` for the
signature's timestamp) so the tests drive the backoff without waiting for it.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Any

import aiohttp
import structlog
from structlog.contextvars import bound_contextvars

from sard.alerts.clock import clock_hint
from sard.alerts.durable import DurableOutbox, QueuedAlert, StoreDown
from sard.alerts.sender import Outcome, Signer, attempt, backoff_s, redact_url
from sard.config.alerts import AlertsConfig

log = structlog.get_logger("sard.alerts")
STORAGE_CHECK_S = 2.0
"""How often the sender checks that its outbox file is still in place (real time)."""


class SenderLoop:
    """Delivers ``outbox``'s queue to ``url``; idles when no webhook is configured."""

    def __init__(
        self,
        config: AlertsConfig,
        outbox: DurableOutbox,
        *,
        url: str | None,
        signer: Signer | None,
        wall_clock: Callable[[], float],
        monotonic: Callable[[], float],
        sleep: Callable[[float], Awaitable[None]],
        rand: Callable[[], float],
        store_retry_s: float,
    ) -> None:
        self.config = config
        self._outbox = outbox
        self._url = url
        self._signer = signer
        self._wall = wall_clock
        self._mono = monotonic
        self._sleep = sleep
        self._rand = rand
        self._store_retry_s = store_retry_s
        self._not_before = 0.0
        """No attempt before this (monotonic s): the endpoint's last ``Retry-After``."""
        self.last_error: str | None = None
        self.rejecting: str | None = None
        """The receiver's last refusal (alert id: reason) since the last delivery."""

    async def run(self) -> None:
        """The sender loop (a long-lived task; cancel it to stop — rows stay queued)."""
        outbox = self._outbox
        timeout = aiohttp.ClientTimeout(total=self.config.timeout_s)
        async with aiohttp.ClientSession(timeout=timeout) as http:
            while True:
                outbox.wakeup.clear()
                await outbox.verify_storage()
                await outbox.persist_pending()
                item, wait = self._next_due()
                if item is not None and wait is not None and wait <= 0:
                    await self._deliver(http, item)
                    continue
                if outbox.needs_retry():
                    wait = self._store_retry_s if wait is None else min(wait, self._store_retry_s)
                await self._wait(wait)

    async def enable_endpoint(self) -> None:
        """Re-enable an endpoint a 410 disabled (the operator fixed the receiver)."""
        if self._url is not None:
            await self._outbox.enable_endpoint(self._url)

    def _next_due(self) -> tuple[QueuedAlert | None, float | None]:
        if self._url is None or self._outbox.endpoint_disabled is not None:
            return None, None
        queued = [it for it in self._outbox.items.values() if it.row.state == "queued"]
        if not queued:
            return None, None
        item = min(queued, key=lambda it: (it.due, it.row.created_at))
        due = max(item.due, self._not_before)
        return item, due - self._mono()

    async def _wait(self, delay: float | None) -> None:
        waiter = asyncio.ensure_future(self._outbox.wakeup.wait())
        # a real-time tick too: the loop checks its outbox file (`verify_storage`) that often
        tasks: set[asyncio.Future[Any]] = {
            waiter,
            asyncio.ensure_future(asyncio.sleep(STORAGE_CHECK_S)),
        }
        if delay is not None:
            tasks.add(asyncio.ensure_future(self._sleep(delay)))
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    async def _deliver(self, http: aiohttp.ClientSession, item: QueuedAlert) -> None:
        with bound_contextvars(alert=item.row.id, session=item.row.session_id):
            await self._attempt(http, item)

    async def _attempt(self, http: aiohttp.ClientSession, item: QueuedAlert) -> None:
        assert self._signer is not None and self._url is not None
        outbox, row = self._outbox, item.row
        body = row.body
        if body is None:
            try:
                body = await outbox.db(lambda s: s.body_of(row.id), write=False)
            except StoreDown:
                item.due = self._mono() + self._store_retry_s
                return
            if body is None:  # gone from the database (deleted by hand): nothing to send
                log.error("alert_missing", alert=row.id)
                del outbox.items[row.id]
                return
        row.attempts += 1
        outcome = await attempt(
            http,
            self._url,
            self._signer,
            msg_id=row.id,
            body=body,
            content_type=row.content_type,
            now_s=self._wall(),
        )
        # A durable row's body is read again for its next attempt; memory holds only the due.
        row.body = None if item.durable else body
        row.last_status = outcome.status
        bound = log.bind(attempt=row.attempts, status=outcome.status)
        if outcome.kind == "delivered":
            now = self._wall()
            row.state, row.delivered_at, row.last_error = "delivered", now, None
            outbox.counts.delivered += 1
            self.rejecting = None
            bound.info("alert_delivered", latency_s=round(now - row.created_at, 3))
            # A 2xx speaks for the endpoint (as Retry-After does): the alerts that were backing
            # off while it was down go now, not minutes later when their own backoff ends.
            mono = self._mono()
            for other in outbox.items.values():
                if other.row.state == "queued" and other.due > mono:
                    other.due = mono
        elif outcome.kind == "rejected":
            # Never given up (the flight's one alert): kept queued with backoff, health says why.
            self._retry_later(item, outcome)
            hint = await asyncio.to_thread(clock_hint, outcome.status)  # reads /run, adjtimex
            self.rejecting = f"{row.id}: {outcome.reason}{hint}"
            bound.error(
                "alert_rejected",
                reason=outcome.reason,
                in_s=round(max(item.due, self._not_before) - self._mono(), 3),
                hint="kept queued and retried with backoff; fix the receiver or webhook_url",
            )
        elif outcome.kind == "disabled":
            row.last_error = outcome.reason
            await self._disable(outcome)
        else:
            self._retry_later(item, outcome)
            bound.warning(
                "alert_retry",
                reason=outcome.reason,
                in_s=round(max(item.due, self._not_before) - self._mono(), 3),
            )
        item.dirty = True
        await outbox.persist_pending()

    def _retry_later(self, item: QueuedAlert, outcome: Outcome) -> None:
        row = item.row
        row.last_error = outcome.reason
        self.last_error = f"{row.id}: {outcome.reason}"
        now = self._mono()
        if outcome.retry_after_s is not None:
            # Retry-After speaks for the endpoint, not just this alert.
            self._not_before = max(self._not_before, now + outcome.retry_after_s)
            item.due = now + outcome.retry_after_s
        else:
            item.due = now + backoff_s(
                row.attempts, self.config.retry_initial_s, self.config.retry_max_s, self._rand()
            )

    async def _disable(self, outcome: Outcome) -> None:
        assert self._url is not None
        url, reason, now = self._url, outcome.reason, self._wall()
        self.last_error = reason
        log.error(
            "webhook_disabled",
            url=redact_url(url),
            reason=reason,
            hint="queued alerts are kept; fix the receiver and re-enable the endpoint",
        )
        await self._outbox.disable_endpoint(url, now, reason)
