"""`DurableOutbox`: the outbox as the alert service keeps it, through a failing disk.

The SQLite store (`sard.alerts.outbox`) runs on ONE thread, the outbox executor, the only one
to touch the connection. Around it this module keeps what the disk may refuse: the sender's
queue (`QueuedAlert`, held in memory until its row is written), the sessions' "alerted" marks
(once-per-session holds while the disk is full) and the operator's files (`OperatorFiles`).

Storage errors (`storage_problem`: disk full, I/O, an unopenable file) never escape: they set
`degraded()` and raise `StoreDown` to the caller, who goes on without the disk.
`persist_pending` writes down what was missed once the disk accepts writes again; only then
does `degraded()` clear. Programming errors (bad SQL) are not translated: they crash.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import structlog

from sard.alerts.files import OperatorFiles
from sard.alerts.outbox import (
    AlertRow,
    IncompatibleOutbox,
    OutboxStore,
    Policy,
    move_aside,
    storage_problem,
)
from sard.alerts.session import Session
from sard.alerts.state import alerts_dir, outbox_path

log = structlog.get_logger("sard.alerts")
T = TypeVar("T")


class StoreDown(Exception):
    """The outbox database is unavailable (the reason is in the degraded state)."""


@dataclass(slots=True)
class QueuedAlert:
    """An alert in the sender's queue, until it is delivered and written down as such."""

    row: AlertRow
    due: float = 0.0
    """When to try next (the injected monotonic clock, s)."""
    durable: bool = True
    """Its row is committed; False while the disk refuses it (held in memory, still sent)."""
    dirty: bool = False
    """Its delivery state changed since it was last written."""
    session: Session | None = None
    """Its session, written with the row if that is written late; None for a row loaded from
    the outbox (the session is read back from the file if the file is lost)."""


@dataclass(slots=True)
class Counters:
    """Alerts per final state: what the outbox held at start, plus what this run saw."""

    delivered: int = 0
    failed: int = 0
    local: int = 0


async def run_in(pool: ThreadPoolExecutor, fn: Callable[[], T]) -> T:
    """``fn()`` on ``pool``, awaited from the event loop."""
    return await asyncio.get_running_loop().run_in_executor(pool, fn)


class DurableOutbox:
    """The store on its own thread, plus the queue, the marks and the files the disk missed.

    ``files_pool`` writes the operator's files (the service's build executor: file work off
    the loop); ``url`` is the webhook whose disabled mark is loaded with the queue.
    """

    def __init__(
        self,
        state_dir: Path,
        *,
        url: str | None,
        policy: Policy,
        files_pool: ThreadPoolExecutor,
        monotonic: Callable[[], float],
        max_page_count: int | None = None,
    ) -> None:
        self.state_dir = state_dir
        self._url = url
        self._policy: Policy = policy
        self.files = OperatorFiles(alerts_dir(state_dir), files_pool)
        self._mono = monotonic
        self._max_page_count = max_page_count
        self._db_pool = ThreadPoolExecutor(1, thread_name_prefix="sard-outbox")
        self._store: OutboxStore | None = None
        self._store_id: tuple[int, int] | None = None
        """(st_dev, st_ino) of the outbox file the store has open."""
        self.items: dict[str, QueuedAlert] = {}
        self.counts = Counters()
        self._counts_loaded = False
        self.endpoint_disabled: str | None = None
        """Why the webhook endpoint is disabled (a 410), as stored; None: enabled."""
        self.wakeup = asyncio.Event()
        """Set when the sender has something new to do."""
        self._alerted: dict[str, set[int | None]] = {}
        self._local_ids: set[str] = set()
        self._degraded: dict[str, str] = {}
        self._storage_note: str | None = None
        """A storage event the operator must hear of (a file moved aside, a deleted outbox)."""
        self._opened = False
        self._closed = False

    @property
    def store(self) -> OutboxStore | None:
        """The open store (None while the database cannot be opened); outbox thread only."""
        return self._store

    # -- lifecycle ---------------------------------------------------------------------------

    async def open(self) -> None:
        """Open (or create) the database and load the queue; never fails on the disk."""
        self._opened = True
        await self._open_store()

    async def close(self) -> None:
        """Close the database and stop the outbox thread (after the work already submitted)."""
        self._closed = True
        store, self._store = self._store, None
        if store is not None:
            await run_in(self._db_pool, store.close)
        await run_in(self._db_pool, lambda: None)  # after the work already submitted
        await asyncio.to_thread(self._db_pool.shutdown, wait=True)  # the join, off the loop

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
                    "outbox_moved_aside",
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
            store, pending, counts, disabled = await run_in(self._db_pool, opener)
        except Exception as err:
            reason = storage_problem(err)
            if reason is None:
                raise
            self._set_degraded("db", reason)
            return
        self._store = store
        self.endpoint_disabled = disabled
        if not self._counts_loaded:  # a late open (after a disk fault) keeps what memory saw
            self._counts_loaded = True
            self.counts.delivered += counts.get("delivered", 0)
            self.counts.failed += counts.get("failed", 0)
            self.counts.local += counts.get("local", 0)
        for row in pending:
            if row.id not in self.items:
                self.items[row.id] = QueuedAlert(row)
        self._clear_degraded("db")
        if pending:
            log.info("outbox_resumed", undelivered=len(pending), ids=[r.id for r in pending])
            self.wakeup.set()

    async def db(self, fn: Callable[[OutboxStore], T], *, write: bool = True) -> T:
        """Run ``fn(store)`` on the outbox thread; storage errors become degraded + `StoreDown`.

        Only a successful *write* clears the degraded state (reads still work on a full disk),
        and only once no alert is left held in memory: a nearly full disk takes a small
        session-log row yet refuses the alert.
        """
        store = self._store
        if store is None:
            raise StoreDown(self._degraded.get("db", "outbox not open"))
        try:
            result = await run_in(self._db_pool, lambda: fn(store))
        except Exception as err:
            reason = storage_problem(err)
            if reason is None:
                raise
            self._set_degraded("db", reason)
            raise StoreDown(reason) from err
        if write and all(it.durable for it in self.items.values()):
            self._clear_degraded("db")
        return result

    # -- degraded state ----------------------------------------------------------------------

    def _set_degraded(self, part: str, reason: str) -> None:
        if self._degraded.get(part) != reason:
            log.error("outbox_degraded", part=part, reason=reason)
        self._degraded[part] = reason

    def _clear_degraded(self, part: str) -> None:
        if self._degraded.pop(part, None) is not None:
            log.info("outbox_recovered", part=part)

    def degraded(self) -> str | None:
        """What is wrong with the storage, part by part (None: fully durable)."""
        notes = dict(self._degraded)
        if self.files.problem is not None:
            notes["files"] = self.files.problem
        if self._storage_note is not None:
            notes["file"] = self._storage_note
        return "; ".join(f"{k}: {v}" for k, v in sorted(notes.items())) or None

    def needs_retry(self) -> bool:
        """Something waits for the disk: the sender should come back to `persist_pending`."""
        return (
            bool(self._degraded)
            or self.files.problem is not None
            or any(it.dirty or not it.durable for it in self.items.values())
        )

    # -- alerts ------------------------------------------------------------------------------

    async def suppressed(self, session_id: str, track_id: int | None) -> bool:
        """The session (or the track, under ``per_target``) already alerted: memory, then disk."""
        if self._suppressed_in_memory(session_id, track_id):
            return True
        policy = self._policy
        with contextlib.suppress(StoreDown):
            return await self.db(lambda s: s.suppressed(session_id, track_id, policy), write=False)
        return False

    def _suppressed_in_memory(self, session_id: str, track_id: int | None) -> bool:
        seen = self._alerted.get(session_id)
        if not seen:
            return False
        return self._policy == "once_per_session" or track_id in seen

    async def commit(self, row: AlertRow, session: Session) -> tuple[bool, bool]:
        """Write the alert and the session mark in one transaction: ``(durable, inserted)``.

        The sender learns of the row from a callback on the executor future, so that a caller
        cancelled mid-commit (the row is committed all the same) cannot strand it unsent.
        """
        store, policy = self._store, self._policy
        if store is not None:
            fut = asyncio.get_running_loop().run_in_executor(
                self._db_pool,
                lambda: store.insert_alert(
                    row,
                    session_kind=session.kind,
                    session_started_at=session.started_at,
                    policy=policy,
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
            if row.id not in self.items:
                self.items[row.id] = QueuedAlert(row, self._mono(), durable, session=session)
                self.wakeup.set()
        elif row.id not in self._local_ids:
            self._local_ids.add(row.id)
            self.counts.local += 1

    # -- the endpoint's mark -----------------------------------------------------------------

    async def disable_endpoint(self, url: str, now: float, reason: str) -> None:
        """A 410: nothing more goes to ``url``, also after restarts (best effort on disk)."""
        self.endpoint_disabled = reason
        with contextlib.suppress(StoreDown):
            await self.db(lambda s: s.disable_endpoint(url, now, reason))

    async def enable_endpoint(self, url: str) -> None:
        """The operator fixed the receiver: send to ``url`` again, now."""
        with contextlib.suppress(StoreDown):
            await self.db(lambda s: s.enable_endpoint(url))
        self.endpoint_disabled = None
        self.wakeup.set()

    # -- catching up with the disk -----------------------------------------------------------

    async def verify_storage(self) -> None:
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

        if await run_in(self._db_pool, identity) == opened:
            return
        queued = [it for it in self.items.values() if it.row.state == "queued"]

        def rescue() -> None:  # the open connection still reads the unlinked file
            for item in queued:
                if item.row.body is None:
                    item.row.body = store.body_of(item.row.id)
                item.session = store.session(item.row.session_id) or item.session
                item.durable = False

        await run_in(self._db_pool, rescue)
        self._store = None
        await run_in(self._db_pool, store.close)
        self._storage_note = (
            f"the outbox file was deleted or replaced while running (state directory "
            f"{self.state_dir} removed?): recreated, {len(queued)} queued alert(s) re-saved"
        )
        log.error("outbox_lost", path=str(path), requeued=len(queued))
        await self._open_store()

    async def persist_pending(self) -> None:
        """Write what the disk missed: volatile alerts, state changes, alert files; drop
        finished items."""
        if self._store is None and self._opened and not self._closed:
            await self._open_store()
        await self.files.write_held()
        wrote = False
        for item in list(self.items.values()):
            if not item.durable or item.dirty:
                try:
                    await self.db(_persister(item))
                except StoreDown:
                    return
                item.durable, item.dirty, wrote = True, False, True
            if item.row.state != "queued":
                del self.items[item.row.id]
        if wrote and all(it.durable for it in self.items.values()):
            self._clear_degraded("db")


def _persister(item: QueuedAlert) -> Callable[[OutboxStore], None]:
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
