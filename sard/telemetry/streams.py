"""`StreamKeeper`: ask the autopilot for every message a pose and the health checks need, and
keep asking until each arrives at its rate.

Stock ArduPilot streams nothing on a companion port until asked (``SRn_*`` = 0), and a ground
station's REQUEST_DATA_STREAM on the same channel resets the rates of a whole group; PX4's
onboard mode streams faster than sard needs and other consumers rely on that. So the keeper
measures before it asks: once a second it looks at each wanted stream's samples in the hub
(`Rates`), leaves one that arrives at 80 % of its rate or more alone, and asks for the others
with MAV_CMD_SET_MESSAGE_INTERVAL. A rejected interval (COMMAND_ACK ≠ ACCEPTED, or no ack)
falls back to REQUEST_DATA_STREAM for the message's ArduPilot group; after no ack the rest of
the round waits for the next check (a silent link would cost a timeout per message). A stream
that stops, or arrives at less than half its rate, is asked for again; the pause between tries
doubles from `RETRY_S` to `RETRY_MAX_S` while it stays missing (a vehicle without a gimbal never
sends one). sard never asks for a rate below what it measured, so it never slows a stream.
"""

from __future__ import annotations

import json
import math
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass
from typing import Literal, Protocol

import structlog
from mavsdk.asyncio import MavsdkError
from mavsdk.asyncio.plugins.mavlink_direct.mavlink_direct import MavlinkDirectAsync
from mavsdk.plugins.mavlink_direct import MavlinkMessage

from sard.config.link import TelemetryConfig

log = structlog.get_logger("sard.telemetry")

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_ACCEPTED = 0
DATA_STREAM_EXTENDED_STATUS = 2
DATA_STREAM_POSITION = 6
DATA_STREAM_EXTRA1 = 10
DATA_STREAM_EXTRA3 = 12
DATA_STREAM_RC_CHANNELS = 3
AUTOPILOT_COMPONENT = 1

KEEP_FRACTION = 0.8
"""A stream measured at this share of the wanted rate or more is left as it is (never lowered)."""
SLOW_FRACTION = 0.5
"""Below this share of the wanted rate a stream counts as dropped and is asked for again."""
RETRY_S = 3.0
RETRY_MAX_S = 30.0
RATE_WINDOW_S = 1.0


@dataclass(frozen=True, slots=True)
class Wanted:
    """One message sard asks for: the hub series that shows it arriving, and its rate."""

    message: str
    msg_id: int
    series: str | None
    """The `TelemetryHub` series fed by it; None where nothing in sard measures it."""
    rate_hz: float
    group: int | None
    """ArduPilot's REQUEST_DATA_STREAM group holding it; None where only an interval brings it."""


def wanted_streams(
    config: TelemetryConfig, *, gimbal: bool = True, terrain: bool = False, rc: bool = False
) -> tuple[Wanted, ...]:
    """What sard asks for, at what rate. ATTITUDE is asked for next to ATTITUDE_QUATERNION
    because it is the attitude REQUEST_DATA_STREAM can bring (EXTRA1), and MAVSDK derives the
    quaternion from it. ``gimbal=False`` (a fixed camera mount): the gimbal's attitude is not
    asked for (nothing uses it). ``terrain`` (a DEM is set): TERRAIN_REPORT at 1 Hz, the
    DEM's cross-check (`sard.service.terrain`; ArduPilot only, in its EXTRA3 group). ``rc``
    (`mavlink.mark_rc_channel` is set): RC_CHANNELS at 2 Hz, the pilot's marking switch."""
    att = config.attitude_rate_hz
    wanted: tuple[Wanted, ...] = (
        Wanted(
            "GLOBAL_POSITION_INT", 33, "position", config.position_rate_hz, DATA_STREAM_POSITION
        ),
        Wanted("ATTITUDE_QUATERNION", 31, "attitude", att, None),
        Wanted("ATTITUDE", 30, "euler", att, DATA_STREAM_EXTRA1),
        Wanted("GPS_RAW_INT", 24, "gps", 5.0, DATA_STREAM_EXTENDED_STATUS),
        Wanted("GIMBAL_DEVICE_ATTITUDE_STATUS", 285, "gimbal", 10.0, DATA_STREAM_EXTRA3),
        Wanted("EXTENDED_SYS_STATE", 245, "in_air", 2.0, DATA_STREAM_EXTENDED_STATUS),
        Wanted("HOME_POSITION", 242, "home", 0.5, None),
        Wanted("SYS_STATUS", 1, None, 1.0, DATA_STREAM_EXTENDED_STATUS),
    )
    if terrain:
        wanted += (Wanted("TERRAIN_REPORT", 136, None, 1.0, DATA_STREAM_EXTRA3),)
    if rc:
        wanted += (Wanted("RC_CHANNELS", 65, None, 2.0, DATA_STREAM_RC_CHANNELS),)
    return wanted if gimbal else tuple(w for w in wanted if w.series != "gimbal")


SERIES_MESSAGES = {
    "position": "GLOBAL_POSITION_INT",
    "attitude": "ATTITUDE_QUATERNION or ATTITUDE",
    "gimbal": "GIMBAL_DEVICE_ATTITUDE_STATUS",
    "gps": "GPS_RAW_INT",
}
"""The MAVLink message behind each pose stream, for the health check's words."""


class Rates(Protocol):
    """What the keeper reads of the hub: a series' age and rate now."""

    def age_s(self, series: str) -> float | None: ...

    def rate_hz(self, series: str, window_s: float) -> float: ...


@dataclass(slots=True)
class _Try:
    next_at: float = -math.inf
    pause_s: float = RETRY_S
    asked: bool = False
    interval_rejected: bool = False


Answer = Literal["accepted", "rejected", "unanswered"]
Call = Callable[[Callable[[], Awaitable[MavlinkMessage | None]]], Awaitable[MavlinkMessage | None]]


class StreamKeeper:
    """Decides, once per `check`, which wanted streams to ask for, and asks; see the module."""

    def __init__(
        self,
        wanted: tuple[Wanted, ...],
        rates: Rates,
        direct: MavlinkDirectAsync,
        call: Call,
        target_system: int,
    ) -> None:
        self.wanted = wanted
        self._rates = rates
        self._direct = direct
        self._call = call
        self._target = target_system
        self._tries = {w.message: _Try() for w in wanted}

    def reset(self) -> None:
        """Forget what was asked (a reconnect: the autopilot may have rebooted)."""
        self._tries = {w.message: _Try() for w in self.wanted}

    def arriving(self, w: Wanted) -> bool:
        """The stream arrives, and at no less than half its rate (slow streams: by age)."""
        if w.series is None:
            return True
        age = self._rates.age_s(w.series)
        if age is None or age > max(3.0 / w.rate_hz, 1.0):
            return False
        if w.rate_hz < 2.0:
            return True
        return self._rates.rate_hz(w.series, 2.0) >= SLOW_FRACTION * w.rate_hz

    async def check(self, now: float) -> None:
        """Ask for each wanted stream that is missing or slow and due for a try."""
        groups: dict[int, float] = {}
        for w in self.wanted:
            state = self._tries[w.message]
            if w.series is not None and not state.asked:
                rate = self._rates.rate_hz(w.series, RATE_WINDOW_S)
                if (w.rate_hz < 2.0 or rate >= KEEP_FRACTION * w.rate_hz) and self.arriving(w):
                    continue  # streams unasked, fast enough: leave it as it is
            elif state.asked and self.arriving(w):
                state.pause_s = RETRY_S
                continue
            if now < state.next_at:
                continue
            if state.asked:
                log.warning(
                    "link_stream_missing",
                    message=w.message,
                    age_s=None if w.series is None else self._rates.age_s(w.series),
                    wanted_hz=w.rate_hz,
                )
            state.pause_s = min(RETRY_MAX_S, 2 * state.pause_s) if state.asked else RETRY_S
            state.next_at = now + state.pause_s
            state.asked = True
            answer = "rejected" if state.interval_rejected else await self._set_interval(w, state)
            if answer == "accepted":
                continue
            if w.group is not None:
                groups[w.group] = max(groups.get(w.group, 0.0), w.rate_hz)
            if answer == "unanswered":
                break  # the link may be gone: the rest waits for the next check, not a timeout each
        for group, rate in groups.items():
            await self._request_data_stream(group, rate)

    async def _set_interval(self, w: Wanted, state: _Try) -> Answer:
        """SET_MESSAGE_INTERVAL for ``w``, and the autopilot's answer (not accepted: its group
        is asked for instead)."""
        fields = {
            "target_system": self._target,
            "target_component": AUTOPILOT_COMPONENT,
            "command": MAV_CMD_SET_MESSAGE_INTERVAL,
            "confirmation": 0,
            "param1": float(w.msg_id),
            "param2": 1e6 / w.rate_hz,
            "param3": 0.0,
            "param4": 0.0,
            "param5": 0.0,
            "param6": 0.0,
            "param7": 0.0,
        }
        cmd = self._message("COMMAND_LONG", fields)
        try:
            ack = await self._call(lambda: self._direct.send_command(cmd))
            result = int(json.loads(ack.fields_json)["result"]) if ack is not None else -1
        except (MavsdkError, RuntimeError, TimeoutError) as err:
            log.warning("link_stream_unanswered", message=w.message, error=str(err))
            return "unanswered"
        except (ValueError, KeyError, TypeError) as err:
            log.warning("link_stream_unanswered", message=w.message, error=f"bad ack: {err}")
            return "unanswered"
        if result != MAV_RESULT_ACCEPTED:
            state.interval_rejected = True
            log.warning("link_stream_rejected", message=w.message, result=result, fallback=w.group)
            return "rejected"
        log.info("link_stream_requested", message=w.message, rate_hz=w.rate_hz, via="interval")
        return "accepted"

    async def _request_data_stream(self, group: int, rate_hz: float) -> None:
        """REQUEST_DATA_STREAM: no acknowledgement exists; the next checks see if it worked."""
        fields = {
            "target_system": self._target,
            "target_component": AUTOPILOT_COMPONENT,
            "req_stream_id": group,
            "req_message_rate": max(1, math.ceil(rate_hz)),
            "start_stop": 1,
        }
        try:
            await self._call(
                lambda: self._direct.send_message(self._message("REQUEST_DATA_STREAM", fields))
            )
        except (MavsdkError, RuntimeError, TimeoutError) as err:
            log.warning("link_stream_unanswered", group=group, error=str(err))
            return
        log.info(
            "link_stream_requested",
            group=group,
            rate_hz=fields["req_message_rate"],
            via="data_stream",
        )

    def _message(self, name: str, fields: Mapping[str, float]) -> MavlinkMessage:
        return MavlinkMessage(
            message_name=name,
            system_id=0,
            component_id=0,
            target_system_id=self._target,
            target_component_id=AUTOPILOT_COMPONENT,
            fields_json=json.dumps(fields),
        )
