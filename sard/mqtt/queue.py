"""The MQTT outbox: messages waiting for the broker, in one SQLite file beside the alerts'.

The design of the alert outbox (`sard.alerts.outbox`, `sard.alerts.durable`): a file of its
own in the state directory (``mqtt.sqlite3``), WAL with ``synchronous=FULL`` (a queued message
survives a power cut), ONE thread that owns the connection, storage errors translated by
`storage_problem` (the queue goes degraded, the daemon never crashes on a full disk), a file of
another schema moved aside. Messages are kept in insertion order and deleted only once the
broker acknowledged them (QoS 1 PUBACK): a broker outage, or a restart during one, loses none;
beyond ``max_queued`` the oldest go, counted.
"""

from __future__ import annotations

import asyncio
import contextlib
import sqlite3
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import structlog

from sard.alerts.durable import StoreDown, run_in
from sard.alerts.outbox import move_aside, storage_problem

log = structlog.get_logger("sard.mqtt")
T = TypeVar("T")

QUEUE_DB = "mqtt.sqlite3"
SCHEMA = """
CREATE TABLE IF NOT EXISTS messages (
    id         INTEGER PRIMARY KEY AUTOINCREMENT,
    topic      TEXT NOT NULL,
    payload    BLOB NOT NULL,
    created_at REAL NOT NULL,
    alert_id   TEXT
);
"""
COLUMNS = {"id", "topic", "payload", "created_at", "alert_id"}


@dataclass(frozen=True, slots=True)
class Message:
    """One queued message (QoS 1, never retained: status is the only retained topic)."""

    topic: str
    payload: bytes
    created_at: float
    alert_id: str
    """The person message's id (on its snapshot too): an MQTT v5 user property."""
    id: int | None = None
    """Its row (None until stored)."""


class _Store:
    """The SQLite side; outbox thread only."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(path, isolation_level=None, timeout=5.0)
        try:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            found = {r[1] for r in self._db.execute("PRAGMA table_info(messages)")}
            if found and (missing := sorted(COLUMNS - found)):
                raise _Incompatible(f"table messages lacks {', '.join(missing)}")
            self._db.executescript(SCHEMA)
        except BaseException:
            self._db.close()
            raise

    def close(self) -> None:
        self._db.close()

    def add(self, messages: list[Message], max_queued: int) -> int:
        """Append ``messages``; trim to ``max_queued`` (oldest first): the number trimmed."""
        db = self._db
        db.execute("BEGIN IMMEDIATE")
        try:
            db.executemany(
                "INSERT INTO messages(topic, payload, created_at, alert_id) VALUES (?, ?, ?, ?)",
                [(m.topic, m.payload, m.created_at, m.alert_id) for m in messages],
            )
            over = self.count() - max_queued
            if over > 0:
                db.execute(
                    "DELETE FROM messages WHERE id IN "
                    "(SELECT id FROM messages ORDER BY id LIMIT ?)",
                    (over,),
                )
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise
        return max(0, over)

    def head(self, limit: int) -> list[Message]:
        rows = self._db.execute(
            "SELECT id, topic, payload, created_at, alert_id FROM messages ORDER BY id LIMIT ?",
            (limit,),
        ).fetchall()
        return [Message(str(r[1]), bytes(r[2]), float(r[3]), str(r[4]), int(r[0])) for r in rows]

    def delete(self, message_id: int) -> None:
        self._db.execute("DELETE FROM messages WHERE id = ?", (message_id,))

    def count(self) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM messages").fetchone()[0])

    def oldest(self) -> float | None:
        row = self._db.execute("SELECT MIN(created_at) FROM messages").fetchone()
        return None if row[0] is None else float(row[0])


class _Incompatible(Exception):
    """Another schema's file at the queue's path."""


class MqttQueue:
    """The queue, awaited from the event loop; its SQLite work runs on its own thread.

    Storage errors never escape as such: `degraded` says what is wrong and `StoreDown` is
    raised to the caller, who keeps the messages in memory and tries again.
    """

    def __init__(self, state_dir: Path, *, max_queued: int) -> None:
        self.path = state_dir / QUEUE_DB
        self._max = max_queued
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="sard-mqtt-queue")
        self._store: _Store | None = None
        self.degraded: str | None = None
        self.queued = 0
        """Messages on disk (as of the last write or delivery)."""
        self.oldest_at: float | None = None
        """Unix time of the oldest message on disk (its age is the outage's)."""
        self.trimmed = 0
        """Messages dropped over ``max_queued`` this run."""

    async def open(self) -> None:
        """Open (or create) the file and count what a previous run left; never fails on the
        disk (degraded instead, retried by the next call)."""
        with contextlib.suppress(StoreDown):
            await self._refresh()
        if self.queued:
            log.info("mqtt_queue_resumed", queued=self.queued)

    async def close(self) -> None:
        """Close the file and stop the queue's thread (after the work already submitted)."""
        store, self._store = self._store, None
        if store is not None:
            await run_in(self._pool, store.close)
        await asyncio.to_thread(self._pool.shutdown, wait=True)  # the join, off the loop

    async def add(self, messages: list[Message]) -> None:
        """Append, durably (`StoreDown`: not written, keep them and try again)."""
        self.trimmed += await self._call(lambda s: s.add(messages, self._max))
        await self._refresh()

    async def head(self, limit: int = 32) -> list[Message]:
        """The oldest ``limit`` messages, in order."""
        return await self._call(lambda s: s.head(limit))

    async def delivered(self, message: Message) -> None:
        """The broker acknowledged ``message``: off the queue."""
        message_id = message.id
        if message_id is not None:
            await self._call(lambda s: s.delete(message_id))
            await self._refresh()

    async def _refresh(self) -> None:
        self.queued, self.oldest_at = await self._call(lambda s: (s.count(), s.oldest()))

    def _opened(self) -> _Store:
        if self._store is None:
            try:
                self._store = _Store(self.path)
            except _Incompatible as err:
                aside = move_aside(self.path, time.strftime("%Y%m%dT%H%M%S", time.gmtime()))
                log.error("mqtt_queue_moved_aside", reason=str(err), to=str(aside))
                self._store = _Store(self.path)
        return self._store

    async def _call(self, fn: Callable[[_Store], T]) -> T:
        try:
            result = await run_in(self._pool, lambda: fn(self._opened()))
        except Exception as err:
            reason = storage_problem(err)
            if reason is None:
                raise
            if self.degraded != reason:
                log.error("mqtt_queue_degraded", reason=reason)
            self.degraded = reason
            raise StoreDown(reason) from err
        if self.degraded is not None:
            log.info("mqtt_queue_recovered")
            self.degraded = None
        return result
