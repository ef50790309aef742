"""What the fake autopilot hears of the other components on its link: who they are and how they
say they are.

A ground station shows a companion computer by what it sends unasked: its HEARTBEAT (its
``system_status``), ONBOARD_COMPUTER_STATUS and NAMED_VALUE_INT/FLOAT. The fake records each with
its sender's (system, component), so a test reads what a GCS would show, and whether sard sent it
as the vehicle's own component.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sitl.autopilot.link import Handler

MAX_RECORDS = 2000
"""Per kind: a long flight keeps the newest."""


@dataclass
class HeartbeatRecord:
    t: float
    source: tuple[int, int]
    type: int
    autopilot: int
    system_status: int


@dataclass
class NamedValueRecord:
    t: float
    source: tuple[int, int]
    name: str
    value: float
    kind: str
    """``int`` (NAMED_VALUE_INT) or ``float`` (NAMED_VALUE_FLOAT)."""


@dataclass
class ComputerStatusRecord:
    t: float
    source: tuple[int, int]
    fields: dict[str, Any] = field(default_factory=dict)
    """ONBOARD_COMPUTER_STATUS as pymavlink decodes it (``uptime``, ``ram_usage``…)."""


class PeerLog:
    """The heartbeats, onboard-computer statuses and named values received, in order."""

    def __init__(self) -> None:
        self.heartbeats: list[HeartbeatRecord] = []
        self.named_values: list[NamedValueRecord] = []
        self.computer_status: list[ComputerStatusRecord] = []

    def handlers(self) -> dict[str, Handler]:
        return {
            "HEARTBEAT": self._on_heartbeat,
            "NAMED_VALUE_INT": self._on_named_value,
            "NAMED_VALUE_FLOAT": self._on_named_value,
            "ONBOARD_COMPUTER_STATUS": self._on_computer_status,
        }

    def _on_heartbeat(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        rec = HeartbeatRecord(now, src, msg.type, msg.autopilot, msg.system_status)
        _append(self.heartbeats, rec)

    def _on_named_value(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        name = msg.name if isinstance(msg.name, str) else msg.name.decode("ascii", "replace")
        kind = "int" if msg.get_type() == "NAMED_VALUE_INT" else "float"
        _append(self.named_values, NamedValueRecord(now, src, name.rstrip("\x00"), msg.value, kind))

    def _on_computer_status(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        fields = {k: v for k, v in msg.to_dict().items() if k != "mavpackettype"}
        _append(self.computer_status, ComputerStatusRecord(now, src, fields))


def _append(records: list[Any], rec: Any) -> None:
    records.append(rec)
    if len(records) > MAX_RECORDS:
        del records[: len(records) - MAX_RECORDS]
