"""The mission protocol as an autopilot serves it: download, upload, clear (mission type 0).

sard's waypoint marking downloads the mission, inserts a waypoint and uploads it again, so the
fake must play the autopilot's side of both transfers faithfully, retries and timeouts
included, and record every upload for the tests. Fence and rally types are acknowledged and
otherwise ignored. Test hooks: `fail_download`, `item_delay_s` (a slow radio),
`gcs_upload_on_download` (a ground station's upload between sard's download and upload).

The current item (`current_seq`) is kept as the autopilot keeps it: reported by MISSION_CURRENT
(on request and whenever it changes), flagged ``current`` on download by PX4 only, set by
MISSION_SET_CURRENT or MAV_CMD_DO_SET_MISSION_CURRENT. On an upload PX4 takes the item flagged
``current`` as its new current item (none flagged: it keeps the old index), as
``mavlink_mission.cpp`` does; ArduPilot keeps its index whatever is flagged.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl.autopilot.link import Handler
from sitl.scenario import Flavour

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

    def __init__(
        self, mav: mav2.MAVLink, send: Callable[[Any], None], flavour: Flavour = "ardupilot"
    ) -> None:
        self._mav = mav
        self._send = send
        self.flavour = flavour
        self.items: list[dict[str, Any]] = []
        self.current_seq = 0
        """The item the vehicle flies to now (MISSION_CURRENT's ``seq``)."""
        self.uploads: list[list[dict[str, Any]]] = []
        """Every completed upload, in order (an upload of 0 items included)."""
        self.gcs_upload_on_download: list[dict[str, Any]] | None = None
        """When set: as soon as a download ends, these items replace the mission, as if a
        ground station on another link had uploaded them (no ack reaches sard's link)."""
        self.gcs_uploads: list[list[dict[str, Any]]] = []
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
            "MISSION_ACK": self._on_ack,
            "MISSION_SET_CURRENT": self._on_set_current,
        }

    def set(self, items: list[dict[str, Any]], current: int = 0) -> None:
        self.items = [mission_item(i, it) for i, it in enumerate(items)]
        self.current_seq = current

    def mission_current(self) -> Any:
        """MISSION_CURRENT now (what MAV_CMD_REQUEST_MESSAGE 42 is answered with)."""
        return self._mav.mission_current_encode(self.current_seq, len(self.items))

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT; False for a seq out of range."""
        if not 0 <= seq < len(self.items):
            return False
        self.current_seq = seq
        self._send(self.mission_current())
        return True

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
        current = int(self.flavour == "px4" and it["seq"] == self.current_seq)
        answer = self._mav.mission_item_int_encode(
            src[0],
            src[1],
            it["seq"],
            it["frame"],
            it["command"],
            current,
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
            self.current_seq = 0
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
            flagged = [it["seq"] for it in up.items if it["current"]]
            if self.flavour == "px4" and flagged:
                self.current_seq = flagged[0]
            self.current_seq = min(self.current_seq, len(self.items) - 1)
            self._ack(src, mav2.MAV_MISSION_ACCEPTED)
            self._send(self.mission_current())
        else:
            self._request_next(now)

    def _on_ack(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        """The end of a download (the client's ack): a ground station's upload may land now."""
        items = self.gcs_upload_on_download
        if getattr(msg, "mission_type", 0) != 0 or items is None:
            return
        self.gcs_upload_on_download = None
        self.set(items)
        self.gcs_uploads.append(list(self.items))

    def _on_set_current(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        self.set_current(int(msg.seq))

    # ------------------------------------------------------------------ clear
    def _on_clear_all(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        if getattr(msg, "mission_type", 0) == 0:
            self.items = []
            self.current_seq = 0
        self._ack(src, mav2.MAV_MISSION_ACCEPTED, getattr(msg, "mission_type", 0))
