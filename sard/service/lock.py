"""One daemon per state directory: two would share an outbox and both send every alert."""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import os
from collections.abc import AsyncIterator
from pathlib import Path
from types import TracebackType

import structlog

from sard.errors import RuntimeFailure, UsageError

log = structlog.get_logger("sard.service")

LOCK_NAME = "sard.lock"


class StateLock:
    """An exclusive, non-blocking ``flock`` on ``<state_dir>/sard.lock``, released on exit.

    The kernel drops the lock when the process dies (kill -9 included), so a crash never
    leaves a stale lock behind.
    """

    def __init__(self, state_dir: Path) -> None:
        self.path = state_dir / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> StateLock:
        directory = self.path.parent
        try:
            directory.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
        except OSError as err:
            why = err.strerror or str(err)
            if directory.is_symlink() and not directory.exists():
                why = f"a symlink to {os.readlink(directory)}, which does not exist"
            raise UsageError(f"state directory {directory}: {why}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise UsageError(
                f"another sard (pid {holder}) is running on state directory {self.path.parent}"
            ) from err
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def intact(self) -> bool:
        """The lock file at `path` is still the one this lock holds (not deleted or replaced:
        a state directory removed under a running daemon let a second one start on it)."""
        if self._fd is None:
            return False
        try:
            held, there = os.fstat(self._fd), os.stat(self.path)
        except OSError:
            return False
        return (held.st_dev, held.st_ino) == (there.st_dev, there.st_ino)

    def retake(self) -> None:
        """Lock a new lock file at `path` (the directory is created again); `UsageError` if
        another sard got there first."""
        self.release()
        self.acquire()

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> StateLock:
        return self.acquire()

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.release()


LOCK_CHECK_S = 2.0
"""How often the daemon checks that its state lock file is still in place."""


@contextlib.asynccontextmanager
async def held(state_dir: Path) -> AsyncIterator[StateLock]:
    """The state lock, taken and checked off the loop (mkdir, open, flock, stat)."""
    lock = await asyncio.to_thread(StateLock(state_dir).acquire)
    try:
        yield lock
    finally:
        lock.release()


async def keep(lock: StateLock, every_s: float = LOCK_CHECK_S) -> None:
    """Re-take the state lock when its file goes (the state directory deleted under us), so
    that a second daemon is refused; if one got there first, stop rather than share."""
    while True:
        await asyncio.sleep(every_s)
        if await asyncio.to_thread(lock.intact):
            continue
        log.error("state_lock_lost", path=str(lock.path), hint="state directory deleted?")
        try:
            await asyncio.to_thread(lock.retake)
        except UsageError as err:
            raise RuntimeFailure(f"state lock lost and taken by another: {err}") from None
        log.warning("state_lock_retaken", path=str(lock.path))
