"""Reading the outbox a test's service left behind, off the event loop (sqlite and the
directory it creates are blocking calls: the suite's blockbuster guard refuses them in the loop)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from sard.alerts.outbox import OutboxStore
from sard.alerts.state import outbox_path

T = TypeVar("T")


async def read_outbox(state_dir: Path, read: Callable[[OutboxStore], T]) -> T:
    """Open the outbox in ``state_dir``, return ``read(store)``, close it: all on a thread."""

    def run() -> T:
        store = OutboxStore(outbox_path(state_dir))
        try:
            return read(store)
        finally:
            store.close()

    return await asyncio.to_thread(run)
