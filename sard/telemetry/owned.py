"""What must end before MAVSDK is destroyed: its blocking calls in flight and sard's plugins.

MAVSDK 4 aborts the process (``MavsdkImpl::abort_if_references_outlive_us``, SIGABRT) when a
plugin still exists while ``mavsdk_destroy`` runs. Its Python wrapper destroys the plugins it
tracks first, but one whose ``__del__`` the garbage collector is running on *another* thread at
that moment is half-gone: the wrapper skips it (its handle is already taken), the C++ plugin is
still registered, and the daemon dies. That is what aborted the fuzz test once in a full run (the
core: an executor thread collecting a dropped ``ServerUtility`` while the hub destroyed MAVSDK).
So no plugin sard makes is left to the collector: each is adopted here and destroyed on the
loop's thread, after the calls that may be inside it and before MAVSDK.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Any, Protocol, TypeVar

R = TypeVar("R")
P = TypeVar("P", bound="Destroyable")

DRAIN_S = 30.0
"""The longest the hub waits for MAVSDK calls still on executor threads before destroying it."""


class Destroyable(Protocol):
    def destroy(self) -> None: ...


class Owned:
    """The hub's MAVSDK calls in flight and the plugins it destroys (see the module doc)."""

    def __init__(self) -> None:
        self._inflight: set[asyncio.Task[Any]] = set()
        self._plugins: list[Destroyable] = []

    async def call(self, fn: Callable[[], Awaitable[R]], *, timeout_s: float | None = None) -> R:
        """Run one blocking MAVSDK call to its own end, tracked: the caller's cancellation or
        timeout does not stop the executor thread it is on, and `drain` waits for it."""

        async def wrapped() -> R:
            return await fn()

        task = asyncio.ensure_future(wrapped())
        self._inflight.add(task)
        task.add_done_callback(self._inflight.discard)
        task.add_done_callback(_consume_exception)
        async with asyncio.timeout(timeout_s):
            return await asyncio.shield(task)

    def adopt(self, plugin: P) -> P:
        """Keep ``plugin`` until `destroy_plugins` (a strong reference: the collector never
        destroys it)."""
        self._plugins.append(plugin)
        return plugin

    async def drain(self) -> None:
        pending = [t for t in self._inflight if not t.done()]
        if pending:
            await asyncio.wait(pending, timeout=DRAIN_S)

    def destroy_plugins(self) -> None:
        """Destroy every adopted plugin, newest first, on this thread; after `drain`."""
        plugins, self._plugins = self._plugins, []
        for plugin in reversed(plugins):
            plugin.destroy()


def _consume_exception(task: asyncio.Task[Any]) -> None:
    if not task.cancelled():
        task.exception()  # retrieved by the caller if it is still waiting; never "unhandled"
