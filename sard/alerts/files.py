"""`OperatorFiles`: the operator's copy of each alert, ``<state>/alerts/<id>.json`` and ``.jpg``.

Each file is written atomically (temp file, fsync, rename), so a power cut leaves the old file
or the new one, never half of one. A disk that refuses them (full, read-only) never fails the
alert: the files are held in memory (`MAX_UNWRITTEN` alerts at most) and written again with
the outbox (`DurableOutbox.persist_pending`), and `problem` says why meanwhile.
"""

from __future__ import annotations

import asyncio
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import structlog

from sard.alerts import payload as pl
from sard.alerts.outbox import storage_problem

log = structlog.get_logger("sard.alerts")
MAX_UNWRITTEN = 64
"""Alert files held in memory while the disk refuses them (a few hundred kB each)."""


class OperatorFiles:
    """The alert files in ``folder``, written on ``pool`` (file work off the event loop)."""

    def __init__(self, folder: Path, pool: ThreadPoolExecutor) -> None:
        self.folder = folder
        self._pool = pool
        self._unwritten: dict[str, tuple[dict[str, Any], bytes | None]] = {}
        self.problem: str | None = None
        """Why the last write failed, until every held file is written (the degraded state)."""

    async def write(self, alert_id: str, payload: dict[str, Any], jpeg: bytes | None) -> bool:
        """Write the JSON (and the JPEG); False when the disk refused them (they are held)."""
        folder = self.folder

        def write() -> None:
            folder.mkdir(parents=True, exist_ok=True)
            if jpeg is not None:
                _atomic_write(folder / f"{alert_id}.jpg", jpeg)
            _atomic_write(folder / f"{alert_id}.json", pl.operator_copy(payload, jpeg))

        try:
            await asyncio.get_running_loop().run_in_executor(self._pool, write)
        except OSError as err:
            reason = storage_problem(err) or str(err)
            if self.problem != reason:
                log.error("outbox_degraded", part="files", reason=reason)
            self.problem = reason
            if len(self._unwritten) < MAX_UNWRITTEN or alert_id in self._unwritten:
                self._unwritten[alert_id] = (payload, jpeg)
            return False
        self._unwritten.pop(alert_id, None)
        if not self._unwritten and self.problem is not None:
            log.info("outbox_recovered", part="files")
            self.problem = None
        return True

    async def write_held(self) -> None:
        """Write the files the disk refused, oldest first, until it refuses one again."""
        for alert_id, (payload, jpeg) in list(self._unwritten.items()):
            if not await self.write(alert_id, payload, jpeg):
                break


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)  # a half-written temp file must not eat the freed space
        raise
