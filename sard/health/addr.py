"""Where the running daemon's health endpoint listens, told through its state directory.

The daemon writes ``<state_dir>/health.addr`` (``127.0.0.1:8787``) once the endpoint is bound
and removes it at a clean stop; `sard health` reads it first, so it asks the port the daemon
really bound (``health.port = 0``, or a config elsewhere than the default location). A file
left by a killed daemon names a port nobody answers on: `sard health` says so, and the next
start overwrites it.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
from collections.abc import AsyncIterator
from pathlib import Path

ADDR_FILE = "health.addr"
_MAX_BYTES = 64
_LOOPBACK = frozenset({"127.0.0.1", "::1", "localhost"})


def addr_path(state_dir: Path) -> Path:
    return state_dir / ADDR_FILE


def write_addr(state_dir: Path, host: str, port: int) -> Path:
    """Write ``host:port`` atomically (a reader never sees half a line)."""
    path = addr_path(state_dir)
    part = path.with_name(f".{ADDR_FILE}.{os.getpid()}")
    part.write_text(f"{host}:{port}\n", encoding="ascii")
    part.replace(path)
    return path


def read_addr(state_dir: Path) -> tuple[str, int] | None:
    """The advertised ``(host, port)``, or None when there is no file or it is not a loopback
    address with a port (outside input: bounded, never trusted to name another host)."""
    try:
        with addr_path(state_dir).open("rb") as fh:
            text = fh.read(_MAX_BYTES).decode("ascii").strip()
    except (OSError, UnicodeDecodeError):
        return None
    host, _, port = text.rpartition(":")
    if host not in _LOOPBACK or not port.isdigit() or not 0 < int(port) < 65536:
        return None
    return host, int(port)


@contextlib.asynccontextmanager
async def advertised(state_dir: Path, host: str, port: int) -> AsyncIterator[Path]:
    """``health.addr`` for as long as the context runs (files touched off the loop)."""
    path = await asyncio.to_thread(write_addr, state_dir, host, port)
    try:
        yield path
    finally:
        await asyncio.to_thread(path.unlink, missing_ok=True)
