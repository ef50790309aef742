"""Route MAVSDK's own log lines (normally printed to stdout by the C++ core) into structlog."""

from __future__ import annotations

import threading
from typing import Any

import structlog
from mavsdk import LogLevel, log_subscribe

_log = structlog.get_logger("mavsdk")
_lock = threading.Lock()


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


def _on_raw_log(level: int, message: bytes | None, file: bytes | None, line: int, _: Any) -> bool:
    """The C callback: MAVSDK logs what the autopilot sends (STATUSTEXT…), which need not be
    UTF-8. mavsdk's own wrapper decodes strictly, and on a bad byte prints "Error in log
    callback" to stdout (a raw line among journald's JSON) and loses the message; here bad bytes
    become U+FFFD and the line still reaches structlog."""
    try:
        text = message.decode("utf-8", "replace") if message else ""
        where = file.decode("utf-8", "replace") if file else None
        try:
            kind = LogLevel(level)
        except ValueError:
            kind = LogLevel.ERROR
        return _on_log(kind, text, where, line)
    except Exception:  # never raise into C; MAVSDK then prints the line itself
        return False


_callback_ref: Any = None
"""Keeps the ctypes callback alive for as long as MAVSDK may call it."""


def _subscribe() -> None:
    global _callback_ref  # noqa: PLW0603  (see route_mavsdk_logs)
    try:  # mavsdk 4.x: the ctypes prototype and library behind `log_subscribe`
        from mavsdk import logging as mavsdk_logging

        proto = mavsdk_logging.LogCallback
        lib = mavsdk_logging._cmavsdk_lib
    except (ImportError, AttributeError):  # another binding: its own (strict) wrapper
        log_subscribe(_on_log)
        return
    _callback_ref = proto(_on_raw_log)
    lib.mavsdk_log_subscribe(_callback_ref, None)


def route_mavsdk_logs() -> None:
    """(Re)install the process-wide MAVSDK log callback; called by every hub as it starts.

    Subscribing replaces the previous callback (no line is logged twice); doing it per hub
    matters because after an earlier ``Mavsdk`` was destroyed its subscription was seen to be
    gone (the non-UTF-8 STATUSTEXT test failed after another hub had run in the process)."""
    with _lock:
        _subscribe()
