"""`CameraLink`: the camera protocol's messages in (MavlinkDirect), and the requests for them.

Why MavlinkDirect and not MAVSDK's Camera plugin: the plugin gives no CAMERA_FOV_STATUS (the
field of view after a zoom, which is what geolocation needs), no ``time_boot_ms`` (a zoom could
only be stamped on arrival), and downloads the camera's definition file (HTTP or MAVLink FTP) to
offer settings sard never changes. Raw messages give every field, the sender, and the camera's
own clock, stamped by the hub's `Stamper` as the pose messages are (`sard.telemetry.raw`).

A camera is found by its HEARTBEAT (MAV_TYPE_CAMERA, typically component 100) or by the first
camera message heard (an autopilot's camera manager, component 1, sends them as itself). Once
one is known, what it does not stream is asked for with MAV_CMD_REQUEST_MESSAGE to that
component: CAMERA_INFORMATION and VIDEO_STREAM_INFORMATION until they come (the pause doubling
from `RETRY_S` to `RETRY_MAX_S`), CAMERA_FOV_STATUS whenever the newest is older than
`FOV_STALE_S` and at once after CAMERA_SETTINGS reports a new zoom level.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from collections.abc import AsyncGenerator, Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import structlog
from mavsdk.asyncio import MavsdkError
from mavsdk.asyncio.plugins.mavlink_direct.mavlink_direct import MavlinkDirectAsync
from mavsdk.plugins.mavlink_direct import MavlinkMessage

from sard.camera.source import redact
from sard.telemetry.camera_proto import CAMERA_MESSAGES, MESSAGE_IDS, CameraGeometry
from sard.telemetry.raw import Source, Stamper, parse

log = structlog.get_logger("sard.telemetry")

MAV_CMD_REQUEST_MESSAGE = 512
MAV_TYPE_CAMERA = 30
MAV_RESULT_ACCEPTED = 0
RETRY_S = 2.0
RETRY_MAX_S = 30.0
FOV_STALE_S = 2.0
"""A CAMERA_FOV_STATUS older than this is asked for again (a camera that streams it is not)."""
SETTINGS_STALE_S = 5.0
MAX_CAMERAS = 6
"""MAV_COMP_ID_CAMERA … CAMERA6: more camera heartbeats than this are not tracked."""

Call = Callable[[Callable[[], Awaitable[Any]]], Awaitable[Any]]


@dataclass(slots=True)
class _Ask:
    next_at: float = -math.inf
    pause_s: float = RETRY_S


class CameraLink:
    """Feeds `geometry` from the link and asks the camera for what it does not send."""

    def __init__(
        self, geometry: CameraGeometry, stamper: Stamper, clock: Callable[[], float]
    ) -> None:
        self.geometry = geometry
        self._stamper = stamper
        self._clock = clock
        self.cameras: set[Source] = set()
        """Components that sent a camera HEARTBEAT."""
        self._asks = {name: _Ask() for name in CAMERA_MESSAGES}
        self._fov_wanted = False
        self._settings_at: float | None = None
        """When the last CAMERA_SETTINGS arrived (a zoom of NaN counts: it was answered)."""

    def take(self, name: str, system_id: int, component_id: int, fields_json: str) -> None:
        """One message from MavlinkDirect (also the tests' way in, without a link)."""
        raw = parse(name, system_id, component_id, fields_json)
        if raw is None:
            self.geometry.rejected += 1
            return
        if name == "CAMERA_SETTINGS":
            self._settings_at = self._clock()
        if name == "HEARTBEAT":
            if raw.fields.get("type") == MAV_TYPE_CAMERA and len(self.cameras) < MAX_CAMERAS:
                if raw.source not in self.cameras:
                    log.info("camera_component_seen", system=raw.source[0], component=raw.source[1])
                self.cameras.add(raw.source)
            return
        first, known = self.geometry.component is None, self.geometry.info
        now = self._clock()  # only the FOV is a time series: the rest is not stamped
        t = self._stamper.stamp(raw, now) if name == "CAMERA_FOV_STATUS" else now
        changed = self.geometry.take(raw, t)
        if first and self.geometry.component is not None:
            sysid, comp = self.geometry.component
            log.info("camera_chosen", system=sysid, component=comp, message=name)
        info = self.geometry.info
        if changed == "CAMERA_INFORMATION" and info is not None and info != known:
            log.info("camera_information_received", vendor=info.vendor, model=info.model,
                     width=info.width, height=info.height, hfov_deg=info.hfov_deg)  # fmt: skip
        if changed == "zoom":
            self._fov_wanted = True  # the FOV follows the zoom: ask for it now
        elif changed == "VIDEO_STREAM_INFORMATION" and self.geometry.stream_uri:
            stream = self.geometry.stream
            log.info("camera_stream_announced", uri=redact(self.geometry.stream_uri),
                     width=None if stream is None else stream.width,
                     height=None if stream is None else stream.height)  # fmt: skip

    def target(self) -> Source | None:
        """The camera to ask: the one chosen, else the first camera heartbeat."""
        return self.geometry.component or min(self.cameras, default=None)

    def due(self, now: float) -> list[str]:
        """The messages to ask the camera for at ``now`` (each then booked for its next try)."""
        g = self.geometry
        have = {
            "CAMERA_INFORMATION": g.info is not None,
            "VIDEO_STREAM_INFORMATION": g.stream is not None,
            "CAMERA_FOV_STATUS": _fresh(g.fov.latest(), now, FOV_STALE_S) and not self._fov_wanted,
            "CAMERA_SETTINGS": self._settings_at is not None
            and now - self._settings_at <= SETTINGS_STALE_S,
        }
        out = []
        for name, ok in have.items():
            ask = self._asks[name]
            if ok:
                ask.pause_s = RETRY_S
                continue
            if self._fov_wanted and name == "CAMERA_FOV_STATUS":
                self._fov_wanted = False
            elif now < ask.next_at:
                continue
            ask.next_at = now + ask.pause_s
            if name in ("CAMERA_INFORMATION", "VIDEO_STREAM_INFORMATION"):
                ask.pause_s = min(RETRY_MAX_S, 2 * ask.pause_s)
            out.append(name)
        return out

    async def run(self, direct: MavlinkDirectAsync, call: Call) -> None:
        """Subscribe and ask, until cancelled (a task of the hub's stream TaskGroup)."""
        async with asyncio.TaskGroup() as tg:
            for name in ("HEARTBEAT", *CAMERA_MESSAGES):
                tg.create_task(self._consume(direct.subscribe_message(name)), name=f"camera.{name}")
            tg.create_task(self._ask_loop(direct, call), name="camera.requests")

    async def _consume(self, gen: AsyncGenerator[Any, None]) -> None:
        async with contextlib.aclosing(gen) as messages:
            async for m in messages:
                self.take(
                    str(m.message_name), int(m.system_id), int(m.component_id), str(m.fields_json)
                )

    async def _ask_loop(self, direct: MavlinkDirectAsync, call: Call) -> None:
        while True:
            target = self.target()
            if target is not None:
                for name in self.due(self._clock()):
                    if not await self._request(direct, call, target, name):
                        break  # no answer: the camera may be gone; the rest waits a round
            await asyncio.sleep(0.25 if self._fov_wanted else 1.0)

    async def _request(
        self, direct: MavlinkDirectAsync, call: Call, target: Source, name: str
    ) -> bool:
        """MAV_CMD_REQUEST_MESSAGE(``name``) to the camera; False when it did not answer."""
        fields = {
            "target_system": target[0],
            "target_component": target[1],
            "command": MAV_CMD_REQUEST_MESSAGE,
            "confirmation": 0,
            "param1": float(MESSAGE_IDS[name]),
            "param2": 0.0,  # VIDEO_STREAM_INFORMATION: all streams; the others ignore it
            **{f"param{i}": 0.0 for i in range(3, 8)},
        }
        cmd = MavlinkMessage(
            message_name="COMMAND_LONG",
            system_id=0,
            component_id=0,
            target_system_id=target[0],
            target_component_id=target[1],
            fields_json=json.dumps(fields),
        )
        try:
            ack = await call(lambda: direct.send_command(cmd))
            result = int(json.loads(ack.fields_json)["result"]) if ack is not None else -1
        except (MavsdkError, RuntimeError, TimeoutError, ValueError, KeyError, TypeError) as err:
            log.warning("camera_request_unanswered", message=name, component=target[1],
                        error=str(err))  # fmt: skip
            return False
        if result != MAV_RESULT_ACCEPTED:
            log.warning("camera_request_rejected", message=name, component=target[1],
                        result=result)  # fmt: skip
        return True


def _fresh(latest: tuple[float, Any] | None, now: float, limit_s: float) -> bool:
    return latest is not None and now - latest[0] <= limit_s
