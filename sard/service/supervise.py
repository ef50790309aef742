"""How the daemon's tasks end: a graceful stop (`StopRequested`), or a task's exception named
by its task (`supervised` → `TaskFailed`) and reported as one user-facing error
(`first_failure`: a `SardError` of a task as is, exit 2 for a bad URL; else a runtime failure)."""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from typing import Any

import structlog

from sard.errors import RuntimeFailure, SardError

log = structlog.get_logger("sard.service")


class StopRequested(Exception):
    """Raised inside the TaskGroup to cancel every task on a graceful stop."""


class TaskFailed(Exception):
    """A task of the service raised: ``task`` names it, ``__cause__`` is what it raised."""

    def __init__(self, task: str, error: BaseException) -> None:
        super().__init__(f"task {task!r} failed: {type(error).__name__}: {error}")
        self.task = task
        self.error = error


async def supervised(name: str, coro: Coroutine[Any, Any, None]) -> None:
    """Run one task; an exception leaves it as `TaskFailed` naming the task (and is logged
    with its traceback), so the service stops with context instead of a bare traceback."""
    try:
        await coro
    except (StopRequested, asyncio.CancelledError):
        raise
    except Exception as err:
        log.exception("task_failed", task=name)
        raise TaskFailed(name, err) from err


def first_failure(group: BaseExceptionGroup[TaskFailed]) -> SardError:
    """What the CLI reports: a user-facing error of a task as is, else a runtime failure."""
    failures = [e for e in group.exceptions if isinstance(e, TaskFailed)]
    for failure in failures:
        if isinstance(failure.error, SardError):
            return failure.error
    return RuntimeFailure("; ".join(str(f) for f in failures) or "a task failed")
