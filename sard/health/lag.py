"""Event-loop lag: how late a 100 ms timer fires tells whether something blocks the loop."""

from __future__ import annotations

import asyncio
from collections.abc import Callable


async def measure_loop_lag(record: Callable[[float], None], period_s: float = 0.1) -> None:
    """Forever: sleep ``period_s`` and record the lateness (s) of each wake-up."""
    loop = asyncio.get_running_loop()
    while True:
        start = loop.time()
        await asyncio.sleep(period_s)
        record(max(0.0, loop.time() - start - period_s))
