"""Logging never stops the service and never floods the journal (`sard.logs`)."""

from __future__ import annotations

import ast
import io
import logging
import re
from pathlib import Path

from sard.logs import BURST, BURST_WINDOW_S, RepeatFilter, SafeStream

REPO = Path(__file__).resolve().parents[1]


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


_LEVELS = frozenset({"debug", "info", "warning", "error", "exception", "critical"})
_EVENT = re.compile(r"[a-z][a-z0-9]*(_[a-z0-9]+)+")
"""``subject_what_happened`` (``alert_raised``, ``link_down``): one scheme for every event."""


def _log_events(root: Path) -> list[tuple[str, str]]:
    found = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr in _LEVELS
                and "log" in ast.unparse(node.func.value).lower() + "bound"
                and node.args
                and isinstance(node.args[0], ast.Constant)
                and isinstance(node.args[0].value, str)
            ):
                found.append((f"{path}:{node.lineno}", node.args[0].value))
    return found


def test_every_log_event_has_one_naming_scheme() -> None:
    """Issue 20: 17 dotted and 26 snake_case names; a journal query needs one scheme."""
    events = [e for d in ("sard", "sitl") for e in _log_events(REPO / d)]
    assert len(events) > 50  # the scan finds the calls (it would pass vacuously otherwise)
    bad = [f"{where}: {name!r}" for where, name in events if not _EVENT.fullmatch(name)]
    assert not bad, bad
