"""The suite's own guards fail the tests they should: leaked tasks, threads, sockets, task
exceptions nobody retrieved, and sard blocking the event loop (run in a separate pytest with
this conftest)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

LEAKY = """
import asyncio, socket, threading, time

async def test_leaks_a_task():
    asyncio.get_running_loop().create_task(asyncio.sleep(10), name="leaky")

async def test_loses_an_exception():
    async def boom():
        raise RuntimeError("boom")
    task = asyncio.get_running_loop().create_task(boom())
    await asyncio.sleep(0.01)
    del task

def test_leaks_a_thread():
    threading.Thread(target=time.sleep, args=(5,), name="sleepy", daemon=True).start()

KEEP = []

def test_leaks_a_socket():
    KEEP.append(socket.socket())

async def test_clean_async():
    await asyncio.to_thread(time.sleep, 0.01)

def test_clean_sync():
    asyncio.run(asyncio.sleep(0))

async def test_blocks_the_loop(tmp_path):
    from sard.service.lock import StateLock
    StateLock(tmp_path / "state").acquire()  # mkdir, open, flock: inside the event loop

async def test_blocks_off_the_loop(tmp_path):
    from sard.service.lock import StateLock
    lock = await asyncio.to_thread(StateLock(tmp_path / "state").acquire)
    lock.release()
"""


def test_guards_catch_each_leak(pytester: pytest.Pytester) -> None:
    here = Path(__file__).parent
    pytester.makeconftest((here / "conftest.py").read_text(encoding="utf-8"))
    for helper in ("data_support", "model_support"):  # what conftest imports
        pytester.makepyfile(**{helper: (here / f"{helper}.py").read_text(encoding="utf-8")})
    pytester.makeini(
        "[pytest]\nasyncio_mode = auto\nasyncio_default_fixture_loop_scope = function\n"
    )
    pytester.makepyfile(test_leaky=LEAKY)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=7, failed=1, errors=4)
    result.stdout.fnmatch_lines_random(
        [
            "test left asyncio tasks pending: ?'leaky'?",
            # the message, the exception's repr (a bare TimeoutError() still says what it
            # was) and the task it came from
            'unhandled exception in the event loop: ?"Task exception was never retrieved; '
            "RuntimeError('boom'); future=<Task finished*",
            "test left threads running: ?'sleepy'?",
            "test left sockets open: *",
            "*BlockingError: Blocking call to os.mkdir*",
        ]
    )
