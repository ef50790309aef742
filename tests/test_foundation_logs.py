"""Logging never stops the service and never floods the journal (`sard.logs`)."""

from __future__ import annotations

import ast
import io
import json
import logging
import os
import pty
import re
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from sard.logs import BURST, BURST_WINDOW_S, RepeatFilter, SafeStream
from sitl.autopilot import free_udp_port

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


def _run_config(tmp_path: Path) -> Path:
    import cv2
    import numpy as np

    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "0001.png"), np.zeros((48, 64, 3), np.uint8))
    config = tmp_path / "sard.toml"
    config.write_text(
        f'[camera]\nsource = "{frames}"\n[service]\nstate_dir = "{tmp_path / "state"}"\n'
        f'[health]\nport = 0\n[telemetry]\nconnect = "udpin://127.0.0.1:{free_udp_port()}"\n',
        encoding="utf-8",
    )
    return config


def _sard_run_until_started(config: Path, stdout: int) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "sard", "run", "--config", str(config)],
        stdout=stdout, stderr=subprocess.STDOUT, env={**os.environ, "TERM": "dumb"},
    )  # fmt: skip


def _read_until(read: Callable[[], bytes], marker: bytes, within_s: float) -> bytes:
    """Bytes read until ``marker`` appeared (or the child's output ended, or the time ran out)."""
    got = b""
    end = time.monotonic() + within_s
    while marker not in got and time.monotonic() < end:
        chunk = read()
        if not chunk:
            break
        got += chunk
    return got


def test_sard_run_on_a_terminal_logs_for_people_and_names_the_stop_signal(tmp_path: Path) -> None:
    """Issue 16 §5: on a TTY the console renderer, not JSON; the stop says which signal
    (`stop_requested reason=SIGTERM`), not ``StopRequested()``."""
    main_fd, child_fd = pty.openpty()
    proc = _sard_run_until_started(_run_config(tmp_path), child_fd)
    os.close(child_fd)

    def read() -> bytes:
        if not select.select([main_fd], [], [], 1.0)[0]:
            return b"" if proc.poll() is not None else b" "  # nothing yet: keep waiting
        try:
            return os.read(main_fd, 65536)
        except OSError:  # the child closed the terminal
            return b""

    try:
        out = _read_until(read, b"service_started", 60)
        assert b"service_started" in out, out[-2000:]
        proc.send_signal(signal.SIGTERM)
        out += _read_until(read, b"service_stopping", 20)
        assert proc.wait(timeout=20) == 0
        out += _read_until(read, b"\0", 2)  # the rest, until the terminal closes
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(main_fd)
    text = re.sub(r"\x1b\[[0-9;]*m", "", out.decode(errors="replace"))
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert not any(ln.lstrip().startswith("{") for ln in lines), lines[:3]  # no JSON
    stop = [ln for ln in lines if "stop_requested" in ln]
    assert len(stop) == 1 and "[info" in stop[0] and "reason=SIGTERM" in stop[0], stop
    stopping = [ln for ln in lines if "service_stopping" in ln]
    assert stopping and "reason=SIGTERM" in stopping[0] and "StopRequested" not in text


def test_sard_run_into_a_pipe_logs_json_lines_with_the_stop_reason(tmp_path: Path) -> None:
    proc = _sard_run_until_started(_run_config(tmp_path), subprocess.PIPE)
    assert proc.stdout is not None
    stdout = proc.stdout
    try:
        out = _read_until(stdout.readline, b'"service_started"', 60)
        proc.send_signal(signal.SIGTERM)
        out += stdout.read()
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        stdout.close()
    events = [json.loads(ln) for ln in out.decode().splitlines() if ln.startswith("{")]
    assert len(events) == len([ln for ln in out.decode().splitlines() if ln.strip()])
    stop = [e for e in events if e["event"] in ("stop_requested", "service_stopping")]
    assert [(e["event"], e["reason"]) for e in stop] == [
        ("stop_requested", "SIGTERM"), ("service_stopping", "SIGTERM")]  # fmt: skip


def test_a_broken_pipe_leaves_nothing_for_the_final_flush() -> None:
    """The journal's end of stdout gone: the lines still buffered failed again at Python's
    final flush, which exits 120 instead of the service's own code (the fresh-clone run of
    `test_a_closed_log_pipe_never_stops_the_service`). After the first broken pipe the
    descriptor points at /dev/null, so that flush succeeds."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader went away
    inner = io.TextIOWrapper(io.BufferedWriter(io.FileIO(write_end, "w"), buffer_size=1 << 16))
    stream = SafeStream(inner)
    stream.write("a line\n")
    stream.flush()  # EPIPE: dropped and counted
    assert stream.dropped == 1 and stream.gone
    assert stream.write("later\n") == 0 and stream.dropped == 2
    inner.write("what the interpreter flushes at exit\n")
    inner.flush()  # raised BrokenPipeError before the fix
    inner.close()
