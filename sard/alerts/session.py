"""Sessions: one flight from arm to disarm, the unit of "alert once".

A session starts when the vehicle arms (or when the daemon starts, for an autopilot or a
telemetry source that reports no arming state) and ends at disarm. The tracker is pure state,
fed with events and an injected clock; the outbox persists what it needs (the session row and
its "alerted" mark) together with the alert, so a crash cannot alert twice for one session.

If the daemon crashes mid-flight and comes back while the vehicle is still (or again) armed,
the session it left open is resumed — within ``resume_s`` of that session's start — so a
restart does not turn one flight into two alerts.
"""

from __future__ import annotations

import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import structlog

log = structlog.get_logger("sard.alerts.session")

SessionKind = Literal["armed", "unarmed"]


def new_id(prefix: str, now_s: float) -> str:
    """A time-ordered, collision-safe id: ``<prefix>_<ms since epoch, hex><48 random bits>``."""
    return f"{prefix}_{int(now_s * 1000):011x}{secrets.token_hex(6)}"


@dataclass(frozen=True, slots=True)
class Session:
    """One flight. Times are Unix seconds (UTC)."""

    id: str
    kind: SessionKind
    started_at: float
    ended_at: float | None = None

    @property
    def open(self) -> bool:
        return self.ended_at is None


class SessionTracker:
    """Turns armed/disarmed events into sessions.

    ``resume`` is the session the outbox found still open at start-up (see
    `AlertService.open_session`); it is reused by the first `armed` call if it was an armed
    session and started less than ``resume_s`` ago.
    """

    def __init__(
        self,
        *,
        clock: Callable[[], float] = time.time,
        resume: Session | None = None,
        resume_s: float = 3600.0,
    ) -> None:
        self._clock = clock
        self._current: Session | None = None
        self._resume = resume
        self._resume_s = resume_s

    @property
    def current(self) -> Session | None:
        """The open session, if any."""
        return self._current

    def armed(self) -> Session:
        """The vehicle armed: start a session (idempotent while one is open)."""
        if self._current is not None and self._current.open:
            if self._current.kind == "unarmed":
                # The autopilot started reporting arming after all: the flight starts now.
                self._end(self._current)
            else:
                return self._current
        now = self._clock()
        candidate, self._resume = self._resume, None
        if (
            candidate is not None
            and candidate.kind == "armed"
            and candidate.open
            and 0 <= now - candidate.started_at < self._resume_s
        ):
            self._current = candidate
            log.info("session_resumed", session=candidate.id)
            return candidate
        self._current = Session(new_id("ses", now), "armed", now)
        log.info("session_started", session=self._current.id, kind="armed")
        return self._current

    def disarmed(self) -> Session | None:
        """The vehicle disarmed: end the open session and return it (None when none was open)."""
        current = self._current
        if current is None or not current.open:
            return None
        return self._end(current)

    def start_without_arming(self) -> Session:
        """At daemon start, for a source that reports no arming: one session for the whole run."""
        if self._current is not None and self._current.open:
            return self._current
        now = self._clock()
        self._current = Session(new_id("ses", now), "unarmed", now)
        log.info("session_started", session=self._current.id, kind="unarmed")
        return self._current

    def _end(self, session: Session) -> Session:
        now = self._clock()
        ended = replace(session, ended_at=now)
        self._current = ended
        log.info("session_ended", session=ended.id, duration_s=round(now - ended.started_at, 1))
        return ended
