"""The STATUSTEXTs the fake autopilot receives, reassembled from their chunks.

These are what sard tells the pilot, so the tests read them here: a text of one chunk goes
without an id; a longer one comes as 50-character chunks sharing an ``id`` and counting up
``chunk_seq``, ended by a chunk shorter than 50 (or, if that is lost, by a pause).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sitl.autopilot.link import Handler

CHUNK_LEN = 50
"""STATUSTEXT's text field: a chunk this long says more chunks follow."""
FLUSH_AFTER_S = 0.5
"""A chunked text with no chunk for this long is recorded as it stands."""


@dataclass
class StatusTextRecord:
    t: float
    severity: int
    text: str
    id: int
    chunks: list[str]
    source: tuple[int, int]
    t_first: float = float("nan")
    """When the first chunk arrived (`t` is the last chunk's time)."""


class StatusTextLog:
    """Every STATUSTEXT received, in order of completion; times are `time.monotonic()`."""

    def __init__(self) -> None:
        self.records: list[StatusTextRecord] = []
        self._partial: dict[tuple[int, int, int], StatusTextRecord] = {}

    def handlers(self) -> dict[str, Handler]:
        return {"STATUSTEXT": self._on_statustext}

    def _on_statustext(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
        text = text.rstrip("\x00")
        if msg.id == 0:
            self.records.append(StatusTextRecord(now, msg.severity, text, 0, [text], src, now))
            return
        key = (src[0], src[1], msg.id)
        rec = self._partial.get(key)
        if rec is None:
            rec = self._partial[key] = StatusTextRecord(now, msg.severity, "", msg.id, [], src, now)
        if msg.chunk_seq == len(rec.chunks):
            rec.chunks.append(text)
            rec.t = now
        if len(text) < CHUNK_LEN:
            rec.text = "".join(rec.chunks)
            self.records.append(self._partial.pop(key))

    def flush(self, now: float) -> None:
        """Record the chunked texts whose last chunk never came."""
        for key, rec in list(self._partial.items()):
            if now - rec.t > FLUSH_AFTER_S:
                rec.text = "".join(rec.chunks)
                self.records.append(self._partial.pop(key))
