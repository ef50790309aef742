"""Logging never stops the service and never floods the journal (`sard.logs`)."""

from __future__ import annotations

import io
import logging

from sard.logs import BURST, BURST_WINDOW_S, RepeatFilter, SafeStream


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _record(msg: str, name: str = "asyncio") -> logging.LogRecord:
    return logging.LogRecord(name, logging.ERROR, __file__, 1, msg, None, None)


def test_a_repeated_message_is_held_back_then_summarised() -> None:
    """Issue 17 item 4: asyncio logged "accept() out of system resource" 297,644 times in 46 s."""
    clock = Clock()
    f = RepeatFilter(clock)
    passed = [f.filter(_record("socket.accept() out of system resource")) for _ in range(10_000)]
    assert sum(passed) == BURST
    assert f.filter(_record("another message"))  # other messages are not held back
    clock.t += BURST_WINDOW_S
    summary = _record("socket.accept() out of system resource")
    assert f.filter(summary)
    assert f"[{10_000 - BURST} like it held back in" in str(summary.msg)


def test_a_closed_stream_drops_lines_instead_of_raising() -> None:
    inner = io.StringIO()
    stream = SafeStream(inner)
    assert stream.write("one\n") == 4
    inner.close()
    assert stream.write("two\n") == 0
    assert stream.dropped == 1
    stream.flush()  # never raises
    assert not stream.isatty()
