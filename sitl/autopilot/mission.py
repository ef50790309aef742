"""The mission protocol as an autopilot serves it: download, upload, clear (mission type 0).

sard's waypoint marking downloads the mission, appends a waypoint and uploads it again, so the
fake must play the autopilot's side of both transfers faithfully, retries and timeouts
included, and record every upload for the tests. Fence and rally types are acknowledged and
otherwise ignored. Test hooks: `fail_download`, `item_delay_s` (a slow radio).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl.autopilot.link import Handler

MISSION_ITEM_KEYS = (
    "frame", "command", "current", "autocontinue", "param1", "param2", "param3", "param4",
    "x", "y", "z", "mission_type",
)  # fmt: skip
"""The MISSION_ITEM_INT fields the fake stores and records."""

UPLOAD_TIMEOUT_S = 5.0
"""An upload with no item for this long is abandoned, as an autopilot would."""
UPLOAD_RETRY_S = 0.3
"""Ask again for the item awaited when it has not come for this long."""


def mission_item(seq: int, it: dict[str, Any]) -> dict[str, Any]:
    """The stored form of item ``seq``: every `MISSION_ITEM_KEYS` field, 0 where missing."""
    out: dict[str, Any] = {"seq": seq}
    for k in MISSION_ITEM_KEYS:
        out[k] = it.get(k, 0)
    return out


@dataclass
class _Upload:
    count: int
    src: tuple[int, int]
    items: list[dict[str, Any]] = field(default_factory=list)
    last_rx: float = 0.0
    last_req: float = 0.0


class MissionServer:
    """The stored mission and the transfers in progress; ``send`` puts a message on the link."""

    def __init__(self, mav: mav2.MAVLink, send: Callable[[Any], None]) -> None:
        self._mav = mav
        self._send = send
        self.items: list[dict[str, Any]] = []
        self.uploads: list[list[dict[str, Any]]] = []
        """Every completed upload, in order (an upload of 0 items included)."""
        self.fail_download = False
        """Answer a mission download with MISSION_ACK(DENIED) instead of the count."""
        self.item_delay_s = 0.0
        """Answer each MISSION_REQUEST_INT this late (a slow radio or a busy autopilot)."""
        self._later: list[tuple[float, Any]] = []
        self._upload: _Upload | None = None

    def handlers(self) -> dict[str, Handler]:
        """The messages this serves, by MAVLink type name."""
        return {
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request_int,
            "MISSION_REQUEST": self._on_request_int,
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item_int,
            "MISSION_CLEAR_ALL": self._on_clear_all,
        }

    def set(self, items: list[dict[str, Any]]) -> None:
        self.items = [mission_item(i, it) for i, it in enumerate(items)]

    def abort_upload(self) -> None:
        """A reboot forgets the upload in progress."""
        self._upload = None

    def tick(self, now: float) -> None:
        """Retry or abandon the upload, and send the delayed download answers now due."""
        self._upload_retry(now)
        ripe = [m for t, m in self._later if t <= now]
        self._later = [(t, m) for t, m in self._later if t > now]
        for msg in ripe:
            self._send(msg)

    def _ack(self, src: tuple[int, int], result: int, mission_type: int = 0) -> None:
        self._send(self._mav.mission_ack_encode(src[0], src[1], result, mission_type))

    # ------------------------------------------------------------------ download
    def _on_request_list(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        mt = getattr(msg, "mission_type", 0)
        if self.fail_download and mt == 0:
            self._ack(src, mav2.MAV_MISSION_DENIED, mt)
            return
        count = len(self.items) if mt == 0 else 0
        self._send(self._mav.mission_count_encode(src[0], src[1], count, mt))

    def _on_request_int(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        if getattr(msg, "mission_type", 0) != 0 or not 0 <= msg.seq < len(self.items):
            self._ack(src, mav2.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)
            return
        it = self.items[msg.seq]
        answer = self._mav.mission_item_int_encode(
            src[0],
            src[1],
            it["seq"],
            it["frame"],
            it["command"],
            it["current"],
            it["autocontinue"],
            it["param1"],
            it["param2"],
            it["param3"],
            it["param4"],
            int(it["x"]),
            int(it["y"]),
            it["z"],
            0,
        )
        if self.item_delay_s > 0:
            self._later.append((now + self.item_delay_s, answer))
        else:
            self._send(answer)

    # ------------------------------------------------------------------ upload
    def _on_count(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        mt = getattr(msg, "mission_type", 0)
        if mt != 0:
            self._ack(src, mav2.MAV_MISSION_ACCEPTED, mt)
            return
        if msg.count == 0:
            self.items = []
            self.uploads.append([])
            self._ack(src, mav2.MAV_MISSION_ACCEPTED)
            return
        self._upload = _Upload(msg.count, src, last_rx=now)
        self._request_next(now)

    def _request_next(self, now: float) -> None:
        up = self._upload
        if up is None:
            return
        up.last_req = now
        self._send(self._mav.mission_request_int_encode(up.src[0], up.src[1], len(up.items), 0))

    def _upload_retry(self, now: float) -> None:
        up = self._upload
        if up is None:
            return
        if now - up.last_rx > UPLOAD_TIMEOUT_S:
            self._upload = None
        elif now - up.last_req > UPLOAD_RETRY_S:
            self._request_next(now)

    def _on_item_int(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        up = self._upload
        if up is None or getattr(msg, "mission_type", 0) != 0:
            return
        if msg.seq != len(up.items):
            self._request_next(now)
            return
        up.items.append(mission_item(msg.seq, {k: getattr(msg, k) for k in MISSION_ITEM_KEYS}))
        up.last_rx = now
        if len(up.items) == up.count:
            self.items = up.items
            self.uploads.append(list(up.items))
            self._upload = None
            self._ack(src, mav2.MAV_MISSION_ACCEPTED)
        else:
            self._request_next(now)

    # ------------------------------------------------------------------ clear
    def _on_clear_all(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        if getattr(msg, "mission_type", 0) == 0:
            self.items = []
        self._ack(src, mav2.MAV_MISSION_ACCEPTED, getattr(msg, "mission_type", 0))
