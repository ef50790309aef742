"""Route MAVSDK's own log lines (normally printed to stdout by the C++ core) into structlog."""

from __future__ import annotations

import threading

import structlog
from mavsdk import LogLevel, log_subscribe

_log = structlog.get_logger("mavsdk")
_lock = threading.Lock()
_installed = False


def _on_log(level: LogLevel, message: str, file: str | None, line: int) -> bool:
    """Called on MAVSDK's threads; returns True so MAVSDK does not print the line itself."""
    where = f"{file}:{line}" if file else None
    try:
        if level >= LogLevel.ERROR:
            _log.error(message, source=where)
        elif level == LogLevel.WARN:
            _log.warning(message, source=where)
        elif level == LogLevel.INFO:
            _log.info(message, source=where)
        else:
            _log.debug(message, source=where)
    except (OSError, ValueError):  # log stream closed (shutdown): let MAVSDK print it instead
        return False
    return True


def route_mavsdk_logs() -> None:
    """Install the process-wide MAVSDK log callback once (idempotent, thread-safe)."""
    global _installed  # noqa: PLW0603  (MAVSDK's log subscription is process-global too)
    with _lock:
        if not _installed:
            log_subscribe(_on_log)
            _installed = True
