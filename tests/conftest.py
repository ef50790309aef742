"""Test hygiene for the whole suite (after Home Assistant's and aiohttp's habits).

- every test: fails if it leaves threads or sockets behind;
- every async test: fails if it leaves asyncio tasks pending, if a task raised an exception
  that nobody retrieved (the loop's exception handler records it), or if sard's code made a
  blocking call inside the event loop (blockbuster);
- warnings are errors (pyproject: ``filterwarnings = ["error"]``) and each test has a timeout.
"""

from __future__ import annotations

import asyncio
import gc
import inspect
import logging
import os
import threading
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import pytest
import structlog
from blockbuster import BlockBuster, blockbuster_ctx
from data_support import SHARED
from hypothesis import settings
from model_support import bundled_model

TRACEBACK_RENDERING = (
    ("linecache.py", {"checkcache", "updatecache"}),
    ("rich/traceback.py", {"_render_stack", "from_exception", "extract"}),
)
"""A crash logged with its traceback reads the source lines from disk: once per crash, the
price of a readable journal, not a loop that blocks (blockbuster lets these through)."""

settings.register_profile("ci", derandomize=True)
settings.register_profile("thorough", max_examples=2000, deadline=None)
if os.environ.get("CI"):
    # CI runs the same examples every time: a property that fails there fails the same way on
    # a rerun and a developer's machine, never by the luck of a seed (session 11: a fresh
    # clone's random examples found a float edge no run before had). Locally the examples stay
    # random, and `pytest --hypothesis-profile=thorough` hunts with 2000 of them.
    settings.load_profile("ci")

THREAD_GRACE_S = 2.0
ALLOWED_THREAD_PREFIXES: tuple[str, ...] = ()
"""Threads third-party libraries start once per process and never stop (none known yet)."""


def _open_sockets() -> set[str]:
    found: set[str] = set()
    fd_dir = "/proc/self/fd"
    if not os.path.isdir(fd_dir):
        return found
    for fd in os.listdir(fd_dir):
        try:
            target = os.readlink(f"{fd_dir}/{fd}")
        except OSError:
            continue
        if target.startswith("socket:"):
            found.add(f"{fd}->{target}")
    return found


def _leaked_threads(before: set[threading.Thread]) -> list[threading.Thread]:
    return [
        t
        for t in threading.enumerate()
        if t not in before and t.is_alive() and not t.name.startswith(ALLOWED_THREAD_PREFIXES)
    ]


@pytest.fixture(autouse=True)
def _reset_logging() -> Iterator[None]:
    """`sard.cli.main.main` points structlog at the stream of the moment (pytest's capture);
    reset it after each test so later tasks never write to a closed stream."""
    yield
    structlog.reset_defaults()
    logging.getLogger().handlers.clear()


@pytest.fixture(autouse=True)
def _no_leaked_threads_or_sockets() -> Iterator[None]:
    threads_before = set(threading.enumerate())
    sockets_before = _open_sockets()
    yield
    deadline = time.monotonic() + THREAD_GRACE_S
    leaked = _leaked_threads(threads_before)
    while leaked and time.monotonic() < deadline:
        time.sleep(0.05)
        leaked = _leaked_threads(threads_before)
    if leaked:
        pytest.fail(f"test left threads running: {[t.name for t in leaked]}", pytrace=False)
    sockets_left = _open_sockets() - sockets_before
    if sockets_left:  # unreferenced sockets close on collection; only collect when needed
        gc.collect()
        sockets_left = _open_sockets() - sockets_before
    if sockets_left:
        pytest.fail(f"test left sockets open: {sorted(sockets_left)}", pytrace=False)


@pytest.fixture
def blockbuster() -> Iterator[BlockBuster]:
    """sard's own code must never block the event loop (file, socket, lock or sleep calls in a
    coroutine): while an async test runs, such a call raises `BlockingError` where it is made.
    Only calls with a frame of ``sard`` on the stack count: a test's own setup may block."""
    with blockbuster_ctx("sard") as guard:
        for function in guard.functions.values():
            for filename, names in TRACEBACK_RENDERING:
                function.can_block_in(filename, names)
        yield guard


@pytest.fixture
async def _loop_guard(blockbuster: BlockBuster) -> AsyncIterator[None]:
    """Fail an async test that leaves tasks pending or lets a task exception go unretrieved."""
    loop = asyncio.get_running_loop()
    errors: list[dict[str, Any]] = []
    loop.set_exception_handler(lambda _loop, context: errors.append(context))
    yield
    me = asyncio.current_task()
    for _ in range(5):  # let tasks that are already finishing finish
        pending = [t for t in asyncio.all_tasks() if t is not me and not t.done()]
        if not pending:
            break
        await asyncio.sleep(0.01)
    for task in pending:
        task.cancel()
    # mavsdk.asyncio and asyncio.to_thread run blocking calls on the default executor: join it
    # so a failing test reports its own failure, not a thread leak on top.
    await loop.shutdown_default_executor()
    gc.collect()
    loop.set_exception_handler(None)
    if pending:
        pytest.fail(
            f"test left asyncio tasks pending: {[t.get_name() for t in pending]}", pytrace=False
        )
    if errors:
        messages = [_described(c) for c in errors]
        pytest.fail(f"unhandled exception in the event loop: {messages}", pytrace=False)


def _described(context: dict[str, Any]) -> str:
    """The loop's message, the exception's type and text, and the task or future it came from:
    an exception whose text is empty (a bare `TimeoutError`) must still say what it was."""
    parts = [str(context.get("message", ""))]
    if (exc := context.get("exception")) is not None:
        parts.append(repr(exc))
    for key in ("task", "future", "handle"):
        if (what := context.get(key)) is not None:
            parts.append(f"{key}={what!r}"[:300])
    return "; ".join(p for p in parts if p)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    _leave_out_ran(config, items)
    for item in items:
        func = getattr(item, "obj", None)
        if inspect.iscoroutinefunction(func) and isinstance(item, pytest.Function):
            # inside the leak checks (set up after them, torn down before them), outside the
            # test's own fixtures
            names = item.fixturenames
            after = (
                names.index("_no_leaked_threads_or_sockets") + 1
                if "_no_leaked_threads_or_sockets" in names
                else 0
            )
            names.insert(after, "_loop_guard")


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    """With ``$SARD_RAN_LOG`` set, append the node id of each test that ran and passed: CI's
    second pass, beside ../shared, leaves those out and runs the rest (`_leave_out_ran`)."""
    path = os.environ.get("SARD_RAN_LOG")
    if path and report.when == "call" and report.passed:
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(report.nodeid + "\n")


def _leave_out_ran(config: pytest.Config, items: list[pytest.Item]) -> None:
    """With ``$SARD_SKIP_RAN`` naming a `$SARD_RAN_LOG` file, deselect what ran there: the
    second pass runs exactly what the fresh clone skipped or could not collect."""
    path = os.environ.get("SARD_SKIP_RAN")
    if not path:
        return
    with open(path, encoding="utf-8") as fh:
        ran = {line.strip() for line in fh}
    left_out = [item for item in items if item.nodeid in ran]
    if left_out:
        config.hook.pytest_deselected(items=left_out)
        items[:] = [item for item in items if item.nodeid not in ran]


@pytest.fixture
def shared_dir() -> Path:
    """``../shared`` beside the repo, or skip the test with the reason."""
    if not SHARED.is_dir():
        pytest.skip(f"needs the shared data folder at {SHARED}")
    return SHARED


@pytest.fixture
def model() -> str:
    """The RGB detector for the service, demo, fault and health tests: ``$SARD_MODEL`` where the
    user points elsewhere, else the project's own RGB model (``models/rgb/``). Never ../shared:
    what these tests check is sard's behaviour, not one third-party model's."""
    env = os.environ.get("SARD_MODEL")
    if env:
        if not Path(env).is_file():
            pytest.fail(f"SARD_MODEL={env} is not a file", pytrace=False)
        return env
    return str(bundled_model("rgb"))
