"""`AlertService`: once-per-session alerts, the durable outbox and the webhook sender loop.

The daemon calls `raise_alert` for each newly confirmed person and runs `run` as the named
task "alert sender" of its TaskGroup. The flow of one alert:

1. suppressed?  — the session already alerted (or, under ``per_target``, this track did):
   the person goes to the session log only and `raise_alert` returns None;
2. build        — nearest place (offline), annotated JPEG, payload, the exact body bytes
   (build executor: CPU and file work off the event loop);
3. commit       — alert row + the session's "alerted" mark in ONE transaction (outbox
   executor: the single thread that owns the SQLite connection);
4. files        — ``<state>/alerts/<id>.json`` and ``.jpg`` for the operator;
5. send         — the sender loop signs and POSTs it, retrying until a verdict.

Storage trouble (disk full, I/O errors) never escapes: the service reports itself degraded in
`state()`, keeps the alert in memory and still sends it, and writes it down once the disk
recovers. Detection is never blocked on the outbox.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import random
import time
from collections.abc import Awaitable, Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Self, TypeVar

import aiohttp
import cv2
import numpy as np
import numpy.typing as npt
import structlog
from pydantic import SecretStr

from sard.alerts import payload as pl
from sard.alerts.annotate import Box, annotate, encode_jpeg
from sard.alerts.clock import clock_hint, warn_if_unset
from sard.alerts.geocode import Geocoder, NoGeocoder, OfflineGeocoder, Place
from sard.alerts.outbox import (
    AlertRow,
    AlertState,
    IncompatibleOutbox,
    OutboxStore,
    move_aside,
    storage_problem,
)
from sard.alerts.sender import Outcome, Signer, attempt, backoff_s, redact_url
from sard.alerts.session import Session, SessionKind, new_id
from sard.alerts.state import alerts_dir, outbox_path
from sard.config.alerts import AlertsConfig
from sard.config.secrets import read_secret
from sard.errors import ConfigError

log = structlog.get_logger("sard.alerts")
T = TypeVar("T")
MAX_UNWRITTEN = 64
"""Alert files held in memory while the disk refuses them (a few hundred kB each)."""


@dataclass(frozen=True, slots=True)
class Sighting:
    """One confirmed person, as its alert reports it."""

    track_id: int | None
    fix: pl.Fix
    confidence: float
    detected_at: float
    """The frame's capture time (Unix s)."""
    drone: pl.DronePose
    detections: Sequence[Box]
    """Every person box in that frame, with track ids."""
    frame: npt.NDArray[np.uint8] | None
    model: str
    gsd_m: float | None = None
    """Metres per pixel at the person (the 1-σ circle and the scale bar)."""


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


@dataclass(slots=True)
class _Item:
    row: AlertRow
    due: float = 0.0  # monotonic seconds
    durable: bool = True
    dirty: bool = False
    session: Session | None = None
    """Its session, to write with the row if that is written late; None for a row loaded from
    the outbox (the session is read back from the file if it is lost)."""


@dataclass(slots=True)
class _Counters:
    delivered: int = 0
    failed: int = 0
    local: int = 0
    queued: int = 0
    extra: dict[str, int] = field(default_factory=dict)


STORAGE_CHECK_S = 2.0
"""How often the sender checks that its outbox file is still in place."""


class _StoreDown(Exception):
    """The outbox database could not be opened (the reason is in the degraded state)."""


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
            secret = secret if secret is not None else read_secret("webhook_secret")
            if secret is None:
                raise ConfigError(
                    "alerts.webhook_url",
                    [
                        "needs a signing secret: set $SARD_WEBHOOK_SECRET or the systemd "
                        "credential webhook_secret"
                    ],
                )
            self._signer = Signer(secret)
        self._geocoder: Geocoder = (
            geocoder
            if geocoder is not None
            else OfflineGeocoder()
            if config.geocode
            else NoGeocoder()
        )
        self._wall = wall_clock
        self._mono = monotonic
        self._sleep = sleep
        self._rand = rand
        self._store_retry_s = store_retry_s
        self._max_page_count = max_page_count
        self._db_pool = ThreadPoolExecutor(1, thread_name_prefix="sard-outbox")
        self._build_pool = ThreadPoolExecutor(1, thread_name_prefix="sard-alert-build")
        self._store: OutboxStore | None = None
        self._items: dict[str, _Item] = {}
        self._alerted: dict[str, set[int | None]] = {}
        self._local_ids: set[str] = set()
        self._counts_loaded = False
        self._counts = _Counters()
        self._degraded: dict[str, str] = {}
        self._unwritten: dict[str, tuple[dict[str, Any], bytes | None]] = {}
        """Alert files the disk refused (full, read-only): written again with the outbox."""
        self._disabled: str | None = None
        self._not_before = 0.0
        self._last_error: str | None = None
        self._rejecting: str | None = None
        self._storage_note: str | None = None
        """A storage event the operator must hear of (a file moved aside, a deleted outbox)."""
        self._store_id: tuple[int, int] | None = None
        """(st_dev, st_ino) of the outbox file the store has open."""
        self._wakeup = asyncio.Event()
        self._opened = False
        self._closed = False

    def __repr__(self) -> str:
        url = redact_url(self._url) if self._url else None
        return f"AlertService(url={url!r}, state_dir={str(self.state_dir)!r})"

    # -- lifecycle ---------------------------------------------------------------------------

    async def open(self) -> Self:
        """Open (or create) the outbox and load undelivered alerts; never fails on the disk."""
        self._opened = True
        if self._url is not None:
            warn_if_unset()
        await self._open_store()
        if self._store is not None and isinstance(self._geocoder, OfflineGeocoder):
            # Warm the GeoNames index (~1 s) in the background, off the loop.
            self._build_pool.submit(self._geocoder.load)
        return self

    async def aclose(self) -> None:
        """Close the database and stop the executors (waits for work already submitted)."""
        if self._closed:
            return
        self._closed = True
        store, self._store = self._store, None
        if store is not None:
            await asyncio.get_running_loop().run_in_executor(self._db_pool, store.close)
        # Drain both single-thread pools from the loop's side (a no-op queued behind any work,
        # e.g. the geocoder warm-up), so that the joins below do not block the event loop.
        for pool in (self._build_pool, self._db_pool):
            await self._run(pool, lambda: None)
            pool.shutdown(wait=True)

    async def __aenter__(self) -> Self:
        return await self.open()

    async def __aexit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.aclose()

    async def _open_store(self) -> None:
        def opener() -> tuple[OutboxStore, list[AlertRow], dict[str, int], str | None]:
            path = outbox_path(self.state_dir)
            self._store_id = None
            try:
                store = OutboxStore(path, max_page_count=self._max_page_count)
            except IncompatibleOutbox as err:
                # Another version's file: never crash-loop on it; keep it for the operator.
                aside = move_aside(path, time.strftime("%Y%m%dT%H%M%S", time.gmtime()))
                self._storage_note = f"an incompatible outbox ({err}) was moved to {aside.name}"
                log.error(
                    "outbox.moved_aside",
                    reason=str(err),
                    to=str(aside),
                    hint="alerts queued in it were not sent; inspect it with sqlite3",
                )
                store = OutboxStore(path, max_page_count=self._max_page_count)
            try:
                st = os.stat(path)
                self._store_id = (st.st_dev, st.st_ino)
                disabled = store.endpoint_disabled(self._url) if self._url else None
                return store, store.pending(), store.counts(), disabled
            except BaseException:
                store.close()
                raise

        try:
            store, pending, counts, disabled = await self._run(self._db_pool, opener)
        except Exception as err:
            reason = storage_problem(err)
            if reason is None:
                raise
            self._set_degraded("db", reason)
            return
        self._store = store
        self._disabled = disabled
        if not self._counts_loaded:  # a late open (after a disk fault) keeps what memory saw
            self._counts_loaded = True
            self._counts.delivered += counts.get("delivered", 0)
            self._counts.failed += counts.get("failed", 0)
            self._counts.local += counts.get("local", 0)
        for row in pending:
            if row.id not in self._items:
                self._items[row.id] = _Item(row)
        self._clear_degraded("db")
        if pending:
            log.info("outbox.resumed", undelivered=len(pending), ids=[r.id for r in pending])
            self._wakeup.set()

    async def _run(self, pool: ThreadPoolExecutor, fn: Callable[[], T]) -> T:
        return await asyncio.get_running_loop().run_in_executor(pool, fn)

    async def _db(self, fn: Callable[[OutboxStore], T], *, write: bool = True) -> T:
        """Run ``fn(store)`` on the outbox thread; storage errors become degraded + raise.

        Only a successful *write* clears the degraded state (reads still work on a full disk),
        and only once no alert is left held in memory: a nearly full disk takes a small
        session-log row yet refuses the alert.
        """
        store = self._store
        if store is None:
            raise _StoreDown(self._degraded.get("db", "outbox not open"))
        try:
            result = await self._run(self._db_pool, lambda: fn(store))
        except Exception as err:
            reason = storage_problem(err)
            if reason is None:
                raise
            self._set_degraded("db", reason)
            raise _StoreDown(reason) from err
        if write and all(it.durable for it in self._items.values()):
            self._clear_degraded("db")
        return result

    # -- degraded state ----------------------------------------------------------------------

    def _set_degraded(self, part: str, reason: str) -> None:
        if self._degraded.get(part) != reason:
            log.error("outbox.degraded", part=part, reason=reason)
        self._degraded[part] = reason

    def _clear_degraded(self, part: str) -> None:
        if self._degraded.pop(part, None) is not None:
            log.info("outbox.recovered", part=part)

    def state(self) -> AlertsState:
        """Counts and conditions for `/healthz` and `/metrics`."""
        volatile = sum(1 for it in self._items.values() if not it.durable)
        queued = sum(1 for it in self._items.values() if it.row.state == "queued")
        notes = dict(self._degraded)
        if self._storage_note is not None:
            notes["file"] = self._storage_note
        degraded = "; ".join(f"{k}: {v}" for k, v in sorted(notes.items())) or None
        return AlertsState(
            queued=queued,
            delivered=self._counts.delivered,
            failed=self._counts.failed,
            local=self._counts.local,
            endpoint_disabled=self._disabled,
            degraded=degraded,
            volatile=volatile,
            last_error=self._last_error,
            rejecting=self._rejecting,
        )

    # -- sessions ----------------------------------------------------------------------------

    async def open_session(self) -> Session | None:
        """The session a previous run left open (feed it to `SessionTracker(resume=...)`)."""
        try:
            return await self._db(lambda s: s.open_session(), write=False)
        except _StoreDown:
            return None

    async def record_session(self, session: Session) -> None:
        """Persist a session's start or end (best effort: a full disk only degrades)."""
        with contextlib.suppress(_StoreDown):
            await self._db(lambda s: s.save_session(session))

    # -- raising -----------------------------------------------------------------------------

    def _suppressed_in_memory(self, session_id: str, track_id: int | None) -> bool:
        seen = self._alerted.get(session_id)
        if not seen:
            return False
        return self.config.policy == "once_per_session" or track_id in seen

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
        fix, track_id = seen.fix, seen.track_id
        if not pl.valid_position(fix.lat, fix.lon):
            log.error("alert.invalid_fix", session=session_id, track=track_id, lat=fix.lat,
                      lon=fix.lon)  # fmt: skip
            return None
        policy = self.config.policy
        suppressed = self._suppressed_in_memory(session_id, track_id)
        if not suppressed:
            with contextlib.suppress(_StoreDown):
                suppressed = await self._db(
                    lambda s: s.suppressed(session_id, track_id, policy), write=False
                )
        if suppressed:
            await self._log_person(session_id, seen, None)
            return None

        alert_id = new_id("alert", self._wall())
        payload, jpeg = await self._run(
            self._build_pool,
            lambda: self._build(alert_id, session_id, seen),
        )
        # The exact bytes signed and sent on every attempt (base64/multipart per config).
        body, content_type = await self._run(
            self._build_pool, lambda: pl.encode_body(payload, jpeg, self.config.image)
        )
        state: AlertState = "queued" if self._url is not None else "local"
        row = AlertRow(alert_id, session_id, track_id, self._wall(), content_type, body, state)
        started = session_started_at if session_started_at is not None else seen.detected_at
        durable, inserted = await self._commit(row, session_kind, started)
        if not inserted:  # lost a race with a concurrent raise for the same session
            await self._log_person(session_id, seen, None)
            return None
        place = payload["nearest_place"]
        log.warning(
            "alert.raised",
            alert=alert_id,
            session=session_id,
            track=track_id,
            lat=payload["fix"]["lat"],
            lon=payload["fix"]["lon"],
            sigma_m=payload["fix"]["sigma_m"],
            confidence=payload["confidence"],
            place=place["description"] if place else None,
            osm=payload["links"]["osm"],
            durable=durable,
            webhook=self._url is not None,
        )
        await self._log_person(session_id, seen, alert_id)
        await self._write_files(alert_id, payload, jpeg)
        return alert_id

    async def _commit(
        self, row: AlertRow, session_kind: SessionKind, started: float
    ) -> tuple[bool, bool]:
        """Write the alert and the session mark in one transaction: ``(durable, inserted)``.

        The sender learns of the row from a callback on the executor future, so that a caller
        cancelled mid-commit (the row is committed all the same) cannot strand it unsent.
        """
        store, policy = self._store, self.config.policy
        session = Session(row.session_id, session_kind, started)
        if store is not None:
            fut = asyncio.get_running_loop().run_in_executor(
                self._db_pool,
                lambda: store.insert_alert(
                    row, session_kind=session_kind, session_started_at=started, policy=policy
                ),
            )
            fut.add_done_callback(lambda f: self._committed(row, session, f))
            try:
                inserted = await asyncio.shield(fut)
            except Exception as err:
                reason = storage_problem(err)
                if reason is None:
                    raise
                self._set_degraded("db", reason)
            else:
                self._clear_degraded("db")
                return True, inserted
        # The disk failed: hold the alert in memory, send it, write it down later.
        if self._suppressed_in_memory(row.session_id, row.track_id):
            return False, False
        self._accept(row, session, durable=False)
        return False, True

    def _committed(self, row: AlertRow, session: Session, fut: asyncio.Future[bool]) -> None:
        if not fut.cancelled() and fut.exception() is None and fut.result():
            self._accept(row, session, durable=True)

    def _accept(self, row: AlertRow, session: Session, *, durable: bool) -> None:
        """Mark the session alerted in memory and hand the row to the sender (idempotent)."""
        self._alerted.setdefault(row.session_id, set()).add(row.track_id)
        if row.state == "queued":
            if row.id not in self._items:
                self._items[row.id] = _Item(row, self._mono(), durable, session=session)
                self._wakeup.set()
        elif row.id not in self._local_ids:
            self._local_ids.add(row.id)
            self._counts.local += 1

    def _build(
        self, alert_id: str, session_id: str, seen: Sighting
    ) -> tuple[dict[str, Any], bytes | None]:
        fix, frame = seen.fix, seen.frame
        place: Place | None = self._geocoder.nearest(fix.lat, fix.lon)
        payload = pl.build_payload(
            alert_id=alert_id,
            session_id=session_id,
            track_id=seen.track_id,
            fix=fix,
            confidence=seen.confidence,
            detected_at=seen.detected_at,
            drone=seen.drone,
            persons_in_view=len(seen.detections),
            model=seen.model,
            place=place,
        )
        jpeg: bytes | None = None
        if frame is not None:
            fix_text = f"{fix.lat:.6f}, {fix.lon:.6f}  1-sigma {fix.sigma_m:.1f} m"
            try:
                img = annotate(
                    frame,
                    seen.detections,
                    target_track_id=seen.track_id,
                    fix_text=fix_text,
                    sigma_m=fix.sigma_m,
                    gsd_m=seen.gsd_m,
                    max_width=self.config.image_max_px,
                )
                jpeg = encode_jpeg(img, self.config.jpeg_quality)
            except (ValueError, TypeError, cv2.error) as err:
                # A person found is never lost to an image glitch: the alert goes without it.
                log.error("alert.image_failed", alert=alert_id, error=str(err),
                          shape=getattr(frame, "shape", None))  # fmt: skip
        return payload, jpeg

    async def _log_person(self, session_id: str, seen: Sighting, alert_id: str | None) -> None:
        fix = seen.fix
        if alert_id is None:
            log.info(
                "person.logged",
                session=session_id,
                track=seen.track_id,
                lat=round(fix.lat, 7),
                lon=round(fix.lon, 7),
                sigma_m=round(fix.sigma_m, 2),
            )
        with contextlib.suppress(_StoreDown):
            await self._db(
                lambda s: s.log_person(
                    session_id=session_id,
                    t=seen.detected_at,
                    track_id=seen.track_id,
                    lat=fix.lat,
                    lon=fix.lon,
                    sigma_m=fix.sigma_m,
                    confidence=seen.confidence,
                    alert_id=alert_id,
                )
            )

    async def _write_files(
        self, alert_id: str, payload: dict[str, Any], jpeg: bytes | None
    ) -> bool:
        """The operator's copy (JSON + annotated JPEG); kept in memory and retried with the
        outbox (`_persist_pending`) while the disk refuses it."""
        folder = alerts_dir(self.state_dir)

        def write() -> None:
            folder.mkdir(parents=True, exist_ok=True)
            if jpeg is not None:
                _atomic_write(folder / f"{alert_id}.jpg", jpeg)
            _atomic_write(folder / f"{alert_id}.json", pl.operator_copy(payload, jpeg))

        try:
            await self._run(self._build_pool, write)
        except OSError as err:
            self._set_degraded("files", storage_problem(err) or str(err))
            if len(self._unwritten) < MAX_UNWRITTEN or alert_id in self._unwritten:
                self._unwritten[alert_id] = (payload, jpeg)
            return False
        self._unwritten.pop(alert_id, None)
        if not self._unwritten:
            self._clear_degraded("files")
        return True

    # -- endpoint ----------------------------------------------------------------------------

    async def enable_endpoint(self) -> None:
        """Re-enable an endpoint a 410 disabled (the operator fixed the receiver)."""
        if self._url is None:
            return
        url = self._url
        with contextlib.suppress(_StoreDown):
            await self._db(lambda s: s.enable_endpoint(url))
        self._disabled = None
        self._wakeup.set()

    # -- sending -----------------------------------------------------------------------------

    async def run(self) -> None:
        """The sender loop (a long-lived task; cancel it to stop — rows stay queued)."""
        timeout = aiohttp.ClientTimeout(total=self.config.timeout_s)
        async with aiohttp.ClientSession(timeout=timeout) as http:
            while True:
                self._wakeup.clear()
                await self._verify_storage()
                await self._persist_pending()
                item, wait = self._next_due()
                if item is not None and wait is not None and wait <= 0:
                    await self._deliver(http, item)
                    continue
                if self._needs_store_retry():
                    wait = self._store_retry_s if wait is None else min(wait, self._store_retry_s)
                await self._wait(wait)

    async def _verify_storage(self) -> None:
        """The outbox file the store writes to is still the one at its path. A state
        directory deleted under a running daemon left it writing into an unlinked file (and
        health said ok): the queued alerts are read back from it and written to a new one."""
        store, opened = self._store, self._store_id
        if store is None or opened is None:
            return
        path = outbox_path(self.state_dir)

        def identity() -> tuple[int, int] | None:
            try:
                st = os.stat(path)
            except OSError:
                return None
            return st.st_dev, st.st_ino

        if await self._run(self._db_pool, identity) == opened:
            return
        queued = [it for it in self._items.values() if it.row.state == "queued"]

        def rescue() -> None:  # the open connection still reads the unlinked file
            for item in queued:
                if item.row.body is None:
                    item.row.body = store.body_of(item.row.id)
                item.session = store.session(item.row.session_id) or item.session
                item.durable = False

        await self._run(self._db_pool, rescue)
        self._store = None
        await self._run(self._db_pool, store.close)
        self._storage_note = (
            f"the outbox file was deleted or replaced while running (state directory "
            f"{self.state_dir} removed?): recreated, {len(queued)} queued alert(s) re-saved"
        )
        log.error("outbox.lost", path=str(path), requeued=len(queued))
        await self._open_store()

    def _needs_store_retry(self) -> bool:
        return bool(self._degraded) or any(
            it.dirty or not it.durable for it in self._items.values()
        )

    def _next_due(self) -> tuple[_Item | None, float | None]:
        if self._url is None or self._disabled is not None:
            return None, None
        queued = [it for it in self._items.values() if it.row.state == "queued"]
        if not queued:
            return None, None
        item = min(queued, key=lambda it: (it.due, it.row.created_at))
        due = max(item.due, self._not_before)
        return item, due - self._mono()

    async def _wait(self, delay: float | None) -> None:
        waiter = asyncio.ensure_future(self._wakeup.wait())
        # a real-time tick too: the loop checks its outbox file (`_verify_storage`) that often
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

    async def _deliver(self, http: aiohttp.ClientSession, item: _Item) -> None:
        assert self._signer is not None and self._url is not None
        row = item.row
        body = row.body
        if body is None:
            try:
                body = await self._db(lambda s: s.body_of(row.id), write=False)
            except _StoreDown:
                item.due = self._mono() + self._store_retry_s
                return
            if body is None:  # gone from the database (deleted by hand): nothing to send
                log.error("alert.missing", alert=row.id)
                del self._items[row.id]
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
        bound = log.bind(alert=row.id, attempt=row.attempts, status=outcome.status)
        if outcome.kind == "delivered":
            now = self._wall()
            row.state, row.delivered_at, row.last_error = "delivered", now, None
            self._counts.delivered += 1
            self._rejecting = None
            bound.info("alert.delivered", latency_s=round(now - row.created_at, 3))
            # A 2xx speaks for the endpoint (as Retry-After does): the alerts that were backing
            # off while it was down go now, not minutes later when their own backoff ends.
            mono = self._mono()
            for other in self._items.values():
                if other.row.state == "queued" and other.due > mono:
                    other.due = mono
        elif outcome.kind == "rejected":
            # Never given up (the flight's one alert): kept queued with backoff, health says why.
            self._retry_later(item, outcome)
            self._rejecting = f"{row.id}: {outcome.reason}{clock_hint(outcome.status)}"
            bound.error(
                "alert.rejected",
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
                "alert.retry",
                reason=outcome.reason,
                in_s=round(max(item.due, self._not_before) - self._mono(), 3),
            )
        item.dirty = True
        await self._persist_pending()

    def _retry_later(self, item: _Item, outcome: Outcome) -> None:
        row = item.row
        row.last_error = outcome.reason
        self._last_error = f"{row.id}: {outcome.reason}"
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
        self._disabled = reason
        self._last_error = reason
        log.error(
            "webhook.disabled",
            url=redact_url(url),
            reason=reason,
            hint="queued alerts are kept; fix the receiver and re-enable the endpoint",
        )
        with contextlib.suppress(_StoreDown):
            await self._db(lambda s: s.disable_endpoint(url, now, reason))

    async def _persist_pending(self) -> None:
        """Write what the disk missed: volatile alerts, state changes, alert files; drop
        finished items."""
        if self._store is None and self._opened and not self._closed:
            await self._open_store()
        for alert_id, (payload, jpeg) in list(self._unwritten.items()):
            if not await self._write_files(alert_id, payload, jpeg):
                break
        wrote = False
        for item in list(self._items.values()):
            if not item.durable or item.dirty:
                try:
                    await self._db(_persister(item))
                except _StoreDown:
                    return
                item.durable, item.dirty, wrote = True, False, True
            if item.row.state != "queued":
                del self._items[item.row.id]
        if wrote and all(it.durable for it in self._items.values()):
            self._clear_degraded("db")


def _persister(item: _Item) -> Callable[[OutboxStore], None]:
    row, late = item.row, not item.durable
    # Unknown only for a row whose outbox had no session for it (its foreign key forbids that).
    session = item.session or Session(row.session_id, "armed", row.created_at)

    def persist(store: OutboxStore) -> None:
        if late:
            # Written late (the disk was full when it was raised, or the outbox file was lost):
            # the session's row and mark go in the same transaction, as they were.
            store.insert_alert(
                row,
                session_kind=session.kind,
                session_started_at=session.started_at,
                policy="per_target",
            )
            if session.ended_at is not None:  # a session read back from a lost file
                store.save_session(session)
        store.update_alert(row)

    return persist


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)  # a half-written temp file must not eat the freed space
        raise
