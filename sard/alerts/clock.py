"""Is the wall clock worth signing with? A companion computer without a real-time clock boots
with a stale or 1970 time until NTP reaches a server, and Standard Webhooks receivers refuse a
``webhook-timestamp`` more than 5 minutes off (a 401 for a perfectly good alert). sard warns at
start (`warn_if_unset`) and names the clock in a rejection's reason (`clock_hint`); the alert
stays queued either way (`sard.alerts.sender`)."""

from __future__ import annotations

import ctypes
import ctypes.util
import time
from datetime import UTC, datetime
from pathlib import Path

import structlog

log = structlog.get_logger("sard.alerts")

CLOCK_FLOOR = datetime(2026, 1, 1, tzinfo=UTC)
"""No correct clock reads earlier than this release's year (bump it with each release)."""
_TIME_ERROR = 5
"""adjtimex(2)'s clock state for "not synchronised" (the kernel's STA_UNSYNC)."""


TIMESYNC_FLAG = Path("/run/systemd/timesync/synchronized")
"""systemd-timesyncd's mark; the unit's ``ProtectClock=yes`` refuses even a read-only adjtimex."""


def synchronised() -> bool | None:
    """timesyncd's mark, else the kernel's view (``adjtimex`` read-only, no privileges);
    ``None`` where neither can tell."""
    if TIMESYNC_FLAG.exists():
        return True
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        buf = ctypes.create_string_buffer(512)  # struct timex with modes = 0: only a read
        state = int(libc.adjtimex(buf))
    except (OSError, AttributeError):
        return None
    return None if state < 0 else state != _TIME_ERROR


def clock_problem(now_s: float | None = None) -> str | None:
    """Why the wall clock is not to be trusted, or None."""
    now = time.time() if now_s is None else now_s
    if now < CLOCK_FLOOR.timestamp():
        when = datetime.fromtimestamp(now, UTC).strftime("%Y-%m-%d %H:%M")
        return f"the system clock reads {when} UTC, before {CLOCK_FLOOR.year}: it looks unset"
    if synchronised() is False:
        return "the system clock is not NTP-synchronised (adjtimex)"
    return None


def clock_hint(status: int | None) -> str:
    """A suffix for a 4xx rejection's reason when the clock may be the cause."""
    if status is None or not 400 <= status < 500:
        return ""
    problem = clock_problem()
    return "" if problem is None else f" ({problem}; receivers refuse timestamps 5 min off)"


def warn_if_unset() -> None:
    problem = clock_problem()
    if problem is not None:
        log.warning(
            "clock_unset",
            reason=problem,
            hint="signed webhooks may be refused until NTP sets the clock; alerts stay queued",
        )
