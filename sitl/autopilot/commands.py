"""What the fake autopilot answers besides missions: commands, parameters and time sync.

Every COMMAND_LONG/COMMAND_INT is recorded (`CommandRecord`) and acknowledged: accepted for
the commands sard uses (ROI, gimbal, arm, mode, reposition, loiter), UNSUPPORTED for the rest,
or whatever a test forces through `results`. MAV_CMD_REQUEST_MESSAGE and
SET_MESSAGE_INTERVAL are served by the `streams`. Parameters are a small float table,
enough for MAVSDK's and MAVProxy's start-up reads.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl.autopilot.link import Handler
from sitl.autopilot.mission import MissionServer
from sitl.autopilot.profiles import ARDUPILOT_GROUPS
from sitl.autopilot.streams import Schedule, Telemetry

ACCEPTED_COMMANDS = frozenset(
    {
        mav2.MAV_CMD_DO_SET_ROI_LOCATION,
        mav2.MAV_CMD_DO_SET_ROI_NONE,
        mav2.MAV_CMD_COMPONENT_ARM_DISARM,
        mav2.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
        mav2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
        mav2.MAV_CMD_DO_SET_MODE,
        mav2.MAV_CMD_DO_REPOSITION,
        mav2.MAV_CMD_NAV_LOITER_UNLIM,
    }
)
"""Commands acknowledged ACCEPTED without doing anything (the fake flies its scenario)."""


@dataclass
class CommandRecord:
    t: float
    command: int
    kind: Literal["long", "int"]
    params: list[float]
    """COMMAND_LONG: param1..7. COMMAND_INT: param1..4, x, y (degE7 ints), z."""
    frame: int
    source: tuple[int, int]
    result: int


@dataclass
class ParamValueRecord:
    t: float
    source: tuple[int, int]
    name: str
    value: float
    param_type: int


@dataclass
class StreamRequest:
    """A REQUEST_DATA_STREAM received (or injected as a second GCS's, `source` (0, 0))."""

    t: float
    stream_id: int
    rate_hz: int
    start: bool
    source: tuple[int, int]


class CommandServer:
    """Answers commands, PARAM_* and TIMESYNC; ``send`` puts a message on the link."""

    def __init__(
        self,
        mav: mav2.MAVLink,
        send: Callable[[Any], None],
        *,
        schedule: Schedule,
        telemetry: Telemetry,
        system_id: int,
        data_streams: bool = False,
        mission: MissionServer | None = None,
    ) -> None:
        self._mav = mav
        self._mission = mission
        self._send = send
        self._schedule = schedule
        self._telemetry = telemetry
        self.records: list[CommandRecord] = []
        self.data_streams = data_streams
        """Honour REQUEST_DATA_STREAM (the ``ardupilot`` profile); others ignore it, as PX4 does."""
        self.stream_requests: list[StreamRequest] = []
        self.results: dict[int, int] = {}
        """Force a MAV_RESULT for a command id (e.g. DENIED for an ROI)."""
        self.params: dict[str, float] = {"SYSID_THISMAV": float(system_id), "MNT1_TYPE": 6.0}
        self.param_values: list[ParamValueRecord] = []
        """PARAM_VALUEs received: another component's parameters (sard's), as a GCS sees them."""

    def handlers(self) -> dict[str, Handler]:
        return {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "PARAM_VALUE": self._on_param_value,
            "TIMESYNC": self._on_timesync,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
        }

    # ------------------------------------------------------------------ commands
    def _on_command_long(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        params = [
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        ]
        self._command(cmd=msg.command, kind="long", params=params, frame=0, src=src, now=now)

    def _on_command_int(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
        self._command(cmd=msg.command, kind="int", params=params, frame=msg.frame, src=src, now=now)

    def _command(
        self,
        *,
        cmd: int,
        kind: Literal["long", "int"],
        params: list[float],
        frame: int,
        src: tuple[int, int],
        now: float,
    ) -> None:
        """Record, acknowledge, then send the answers (a requested message after its ACK)."""
        result = mav2.MAV_RESULT_ACCEPTED
        replies: list[Any] = []
        if cmd == mav2.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(params[0])
            reply = (
                self._mission.mission_current()
                if msg_id == mav2.MAVLINK_MSG_ID_MISSION_CURRENT and self._mission is not None
                else self._telemetry.requested(msg_id, now)
            )
            if reply is None:
                result = mav2.MAV_RESULT_UNSUPPORTED
            else:
                replies.append(reply)
        elif cmd == mav2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            replies.append(self._telemetry.requested(mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now))
        elif cmd == mav2.MAV_CMD_SET_MESSAGE_INTERVAL:
            forced = self.results.get(cmd, mav2.MAV_RESULT_ACCEPTED)
            if forced != mav2.MAV_RESULT_ACCEPTED:
                result = forced  # rejected: the rate stays as it was
            elif not self._schedule.set_interval(int(params[0]), params[1]):
                result = mav2.MAV_RESULT_UNSUPPORTED
        elif cmd == mav2.MAV_CMD_DO_SET_MISSION_CURRENT and self._mission is not None:
            if not self._mission.set_current(int(params[0])):
                result = mav2.MAV_RESULT_DENIED
        elif cmd not in ACCEPTED_COMMANDS:
            result = mav2.MAV_RESULT_UNSUPPORTED
        result = self.results.get(cmd, result)
        self.records.append(CommandRecord(now, cmd, kind, params, frame, src, result))
        self._send(self._mav.command_ack_encode(cmd, result, 0, 0, src[0], src[1]))
        for reply in replies:
            self._send(reply)

    # ------------------------------------------------------------------ data streams
    def _on_request_data_stream(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        self.request_data_stream(
            int(msg.req_stream_id), int(msg.req_message_rate), bool(msg.start_stop), now, src
        )

    def request_data_stream(
        self, stream_id: int, rate_hz: int, start: bool, now: float, src: tuple[int, int]
    ) -> None:
        """ArduPilot's REQUEST_DATA_STREAM: every stream of the group (all groups for
        MAV_DATA_STREAM_ALL) to ``rate_hz``, or stopped; per-message intervals are overwritten.
        No answer: the message has no acknowledgement."""
        self.stream_requests.append(StreamRequest(now, stream_id, rate_hz, start, src))
        if not self.data_streams:
            return
        groups = (
            ARDUPILOT_GROUPS
            if stream_id == mav2.MAV_DATA_STREAM_ALL
            else {stream_id: ARDUPILOT_GROUPS.get(stream_id, ())}
        )
        for members in groups.values():
            for msg_id in members:
                self._schedule.set_rate_hz(msg_id, rate_hz if start else 0)

    # ------------------------------------------------------------------ parameters
    def _param_value(self, name: str) -> Any:
        names = sorted(self.params)
        return self._mav.param_value_encode(
            name.encode(),
            self.params[name],
            mav2.MAV_PARAM_TYPE_REAL32,
            len(names),
            names.index(name),
        )

    def _on_param_request_list(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        for name in sorted(self.params):
            self._send(self._param_value(name))

    def _on_param_request_read(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        names = sorted(self.params)
        if msg.param_index >= 0 and msg.param_index < len(names):
            name = names[msg.param_index]
        if name in self.params:
            self._send(self._param_value(name))

    def _on_param_value(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        self.param_values.append(
            ParamValueRecord(now, src, name, float(msg.param_value), int(msg.param_type))
        )

    def _on_param_set(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if getattr(msg, "target_component", 0) not in (0, 1):
            return  # addressed to another component (sard's, say), not to the autopilot
        if name:
            self.params[name] = float(msg.param_value)
            self._send(self._param_value(name))

    # ------------------------------------------------------------------ time
    def _on_timesync(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        """Answer a request (tc1 = 0) with our clock in ns; ignore answers to our own."""
        if msg.tc1 == 0:
            self._send(self._mav.timesync_encode(time.monotonic_ns(), msg.ts1))
