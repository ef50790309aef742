"""`SessionLog`: the daemon's record of each session for `sard session export` (map files).

A `PersonSink`: `offer` only appends to a bounded deque (the oldest dropped and counted); the
sink's task drains it, samples the vehicle's position for the path, and writes the session's
record (`sard.integrations.sessions`) atomically on a worker thread, at most once per
`FLUSH_S` and whenever the session ends. The session is the alerts' (`SessionAlerts`, from the
armed state); outside a session nothing is recorded. A disk that refuses the record keeps it
in memory (bounded as ever) and says so in `/healthz` until a write succeeds.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

import structlog

from sard.alerts.outbox import storage_problem
from sard.alerts.session import Session
from sard.health import Check
from sard.integrations.mapfiles import MapPerson, PathPoint
from sard.integrations.sessions import PATH_INTERVAL_S, SessionRecord, prune_records, write_record
from sard.service.reports import PersonReport
from sard.telemetry.hub import TelemetryHub

log = structlog.get_logger("sard.service")

QUEUE_DEPTH = 256
FLUSH_S = 2.0
"""The record is rewritten at most this often while it changes (and at the session's end)."""


class SessionLog:
    """The per-session record in ``<state>/sessions/``; ``session`` gives the open session."""

    name = "session log"

    def __init__(
        self,
        state_dir: Path,
        hub: TelemetryHub,
        session: Callable[[], Session | None],
        *,
        model: str | None = None,
    ) -> None:
        self._state_dir = state_dir
        self._hub = hub
        self._session = session
        self._model = model
        self._queue: deque[tuple[PersonReport, float]] = deque(maxlen=QUEUE_DEPTH)
        self.dropped = 0
        self.record: SessionRecord | None = None
        self._dirty = False
        self.problem: str | None = None
        self.written = 0
        self._last_write = -math.inf

    def offer(self, person: PersonReport) -> None:
        if len(self._queue) == self._queue.maxlen:
            self.dropped += 1
        wall = time.time() - (time.monotonic() - person.frame.t_capture)
        self._queue.append((person, wall))

    async def run(self) -> None:
        try:
            while True:
                await self.step()
                await asyncio.sleep(PATH_INTERVAL_S)
        finally:  # a stop: what is queued goes into the record (the session stays open)
            await asyncio.shield(self.step(final=True))

    async def step(self, *, final: bool = False) -> None:
        """Follow the session, take the queued updates and a path point, write if changed."""
        session = self._session()
        rec = self.record
        if rec is not None and (session is None or session.id != rec.session or not session.open):
            rec.ended_at = (
                session.ended_at if session and session.id == rec.session else time.time()
            )
            self._dirty = True
            await self._flush()
            self.record = rec = None
        if rec is None and session is not None and session.open:
            rec = SessionRecord(session.id, session.kind, session.started_at, model=self._model)
            self.record, self._dirty = rec, True
            removed = await asyncio.to_thread(prune_records, self._state_dir)
            log.info("session_log_started", session=session.id, pruned=removed)
        while self._queue:
            person, wall = self._queue.popleft()
            if rec is not None:
                self._take(rec, person, wall)
        if rec is not None:
            here = self._hub.latest_position()
            if here is not None and rec.waypoint(
                PathPoint(here.lat_deg, here.lon_deg, here.alt_rel_m, time.time())
            ):
                self._dirty = True
            if final or time.monotonic() - self._last_write >= FLUSH_S:
                await self._flush()

    def _take(self, rec: SessionRecord, person: PersonReport, wall: float) -> None:
        where = person.where
        if where is None or not math.isfinite(where.sigma_m):
            rec.unlocated_updates += 1
            return
        at = person.drone
        pose = person.pose
        drone = None
        if pose is not None:
            drone = (pose.lat_deg, pose.lon_deg, pose.alt_m)
        elif at is not None:
            drone = (at.lat_deg, at.lon_deg, at.alt_rel_m)
        rec.person(MapPerson(person.track.track_id, where.lat_deg, where.lon_deg, where.sigma_m,
                             person.confidence, wall, None, drone))  # fmt: skip
        self._dirty = True

    async def _flush(self) -> None:
        rec = self.record
        if rec is None or not self._dirty:
            return
        try:
            await asyncio.to_thread(write_record, self._state_dir, rec)
        except OSError as err:
            reason = storage_problem(err) or str(err)
            if self.problem != reason:
                log.error("session_log_write_failed", session=rec.session, reason=reason)
            self.problem = reason
            return
        self._dirty = False
        self.written += 1
        self._last_write = time.monotonic()
        if self.problem is not None:
            log.info("session_log_recovered", session=rec.session)
            self.problem = None

    def checks(self) -> list[Check]:
        if self.problem is not None:
            return [Check.degraded("session_log", f"cannot write the session record: "
                                   f"{self.problem}")]  # fmt: skip
        rec = self.record
        if rec is None:
            return [Check.ok("session_log", "no open session")]
        return [Check.ok("session_log", f"{rec.session}: {len(rec.persons)} person(s), "
                         f"{len(rec.path)} path point(s)")]  # fmt: skip
