"""structlog setup: JSON lines when stdout is not a TTY (journald), the console renderer on a TTY.

Context is bound with `structlog.contextvars.bound_contextvars` and appears on every line
logged inside it: ``frame`` around a frame's detection, ``track`` around a confirmed person's
report and alert, ``session`` around raising an alert, ``alert`` (and its session) around each
delivery attempt. Event names are ``subject_what_happened`` (``alert_raised``, ``link_down``);
each alert has one canonical line, ``alert_raised``, with everything needed to read it.
Standard-library loggers (aiohttp, asyncio, mavsdk's bridge) are routed through the same
renderer so the journal holds one format.

Logging never stops the service: a write that fails (the journal's pipe closed, EIO) drops
the line and counts it (`SafeStream`), and a stdlib message repeated more than `BURST` times
within `BURST_WINDOW_S` is held back until the window ends, then summarised in one line
(`RepeatFilter`: under fd exhaustion asyncio logged "accept() out of system resource" 297,644
times in 46 s, like journald's own ``RateLimitBurst``).
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

import structlog

LEVELS = {
    "debug": logging.DEBUG,
    "info": logging.INFO,
    "warning": logging.WARNING,
    "error": logging.ERROR,
}


BURST = 10
BURST_WINDOW_S = 10.0


class SafeStream:
    """A text stream whose failed writes are dropped and counted, never raised.

    A broken pipe (the journal or a reader gone for good) also points the stream's descriptor
    at ``/dev/null``: the lines still buffered in ``inner`` would otherwise fail again at the
    interpreter's final flush, which makes Python exit 120 instead of the service's own code."""

    def __init__(self, inner: TextIO) -> None:
        self.inner = inner
        self.dropped = 0
        self.gone = False

    def write(self, text: str) -> int:
        if self.gone:
            self.dropped += 1
            return 0
        try:
            return self.inner.write(text)
        except (OSError, ValueError) as err:
            self._lost(err)  # a closed pipe or file: the line is lost, not the service
            return 0

    def flush(self) -> None:
        try:
            self.inner.flush()
        except (OSError, ValueError) as err:
            self._lost(err)

    def _lost(self, err: Exception) -> None:
        self.dropped += 1
        if isinstance(err, BrokenPipeError) and not self.gone:
            self.gone = True
            try:
                devnull = os.open(os.devnull, os.O_WRONLY)
                try:
                    os.dup2(devnull, self.inner.fileno())
                finally:
                    os.close(devnull)
            except (OSError, ValueError):  # no descriptor (a StringIO): nothing left to flush
                pass

    def isatty(self) -> bool:
        try:
            return self.inner.isatty()
        except (OSError, ValueError):
            return False


class RepeatFilter(logging.Filter):
    """Holds back a stdlib message (logger + format string) repeated more than `BURST` times
    in `BURST_WINDOW_S`; the first line after the window says how many were held back."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__()
        self._clock = clock
        self._seen: dict[tuple[str, str], list[float]] = {}
        """(logger, msg) → [window start, count in window, held back]."""

    def filter(self, record: logging.LogRecord) -> bool:
        now = self._clock()
        key = (record.name, str(record.msg))
        entry = self._seen.get(key)
        if entry is None or now - entry[0] >= BURST_WINDOW_S:
            held = 0 if entry is None else int(entry[2])
            if len(self._seen) > 1000:  # bounded: forget old keys
                self._seen.clear()
            self._seen[key] = [now, 1.0, 0.0]
            if held:
                record.msg = f"{record.msg} [{held} like it held back in {BURST_WINDOW_S:g} s]"
            return True
        entry[1] += 1
        if entry[1] > BURST:
            entry[2] += 1
            return False
        return True


def configure_logging(
    level: str = "info", *, json: bool | None = None, stream: TextIO | None = None
) -> None:
    """Configure structlog and the stdlib root logger once per process."""
    out = SafeStream(stream if stream is not None else sys.stdout)
    as_json = json if json is not None else not out.isatty()
    shared: list[Any] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]
    renderer: Any = (
        structlog.processors.JSONRenderer()
        if as_json
        else structlog.dev.ConsoleRenderer(colors=out.isatty())
    )
    numeric = LEVELS.get(level, logging.INFO)
    structlog.configure(
        processors=[
            *shared,
            structlog.processors.StackInfoRenderer(),
            structlog.processors.format_exc_info,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(numeric),
        logger_factory=structlog.WriteLoggerFactory(file=out),  # type: ignore[arg-type]
        cache_logger_on_first_use=False,
    )
    handler = logging.StreamHandler(out)
    handler.addFilter(RepeatFilter())
    handler.setFormatter(
        structlog.stdlib.ProcessorFormatter(
            processor=renderer,
            foreign_pre_chain=[*shared, structlog.stdlib.add_logger_name],
        )
    )
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(numeric)
