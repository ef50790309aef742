"""`Presence`: what a ground station shows of sard at work, all from sard's own component.

- HEARTBEAT ``system_status``: ``TelemetryHub.heartbeat.status`` from ``status()`` once a
  second (MAVSDK sends the heartbeat; see `sard.telemetry.identity`).
- ONBOARD_COMPUTER_STATUS every ``computer_status_interval_s`` (1 s): the companion's uptime,
  CPU load per core, RAM and temperatures where the machine has them (`sard.health.computer`;
  unknown values as MAVLink's "unused" markers).
- NAMED_VALUE_INT ``SARD_PERS`` (persons confirmed so far) and NAMED_VALUE_FLOAT ``SARD_FPS``
  (frames processed per second) every ``named_value_interval_s`` (5 s): MAVProxy's graph and
  QGroundControl's MAVLink inspector show them.

Nothing is sent while no autopilot is connected; a failed send is logged at most once a minute
and never ends the task.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections.abc import Callable
from typing import Any

import structlog
from mavsdk.asyncio import MavsdkError, System
from mavsdk.asyncio.plugins.mavlink_direct.mavlink_direct import MavlinkDirectAsync
from mavsdk.plugins.mavlink_direct import MavlinkMessage

from sard.config.link import MavlinkConfig
from sard.health.computer import MAX_CORES, ComputerProbe, ComputerSample
from sard.telemetry.hub import TelemetryHub
from sard.telemetry.state import LinkDown

log = structlog.get_logger("sard.mavlink")

TICK_S = 1.0
PERSONS = "SARD_PERS"
FPS = "SARD_FPS"
UINT8_UNUSED = 255
INT8_UNKNOWN = 127
LOG_EVERY_S = 60.0


class Presence:
    """Publishes sard's status on the hub's link; ``run`` until cancelled (see the module)."""

    def __init__(
        self,
        hub: TelemetryHub,
        config: MavlinkConfig,
        *,
        status: Callable[[], int],
        persons: Callable[[], int],
        frames: Callable[[], int],
        probe: ComputerProbe | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.hub = hub
        self.config = config
        self._status = status
        self._persons = persons
        self._frames = frames
        self._probe = probe or ComputerProbe()
        self._clock = clock
        self._t0 = clock()
        self._due = {"computer": -math.inf, "named": -math.inf}
        self._counted: tuple[float, int] = (self._t0, frames())
        self._direct: tuple[System, MavlinkDirectAsync] | None = None
        self._logged_at = -math.inf
        self.sent = 0

    async def run(self) -> None:
        while True:
            self.hub.heartbeat.status = self._status()
            now = self._clock()
            if self._is_due("computer", self.config.computer_status_interval_s, now):
                sample = await asyncio.to_thread(self._probe.read)
                await self._send("ONBOARD_COMPUTER_STATUS", computer_status(sample, time.time()))
            if self._is_due("named", self.config.named_value_interval_s, now):
                await self._send_named_values(now)
            await asyncio.sleep(TICK_S)

    def _is_due(self, what: str, interval_s: float, now: float) -> bool:
        if interval_s <= 0 or now < self._due[what] or not self.hub.connected:
            return False
        self._due[what] = now + interval_s
        return True

    async def _send_named_values(self, now: float) -> None:
        then, counted = self._counted
        frames = self._frames()
        fps = (frames - counted) / (now - then) if now > then else 0.0
        self._counted = (now, frames)
        boot_ms = int(1000 * (now - self._t0)) & 0xFFFFFFFF
        persons = {"time_boot_ms": boot_ms, "name": PERSONS, "value": int(self._persons())}
        await self._send("NAMED_VALUE_INT", persons)
        await self._send("NAMED_VALUE_FLOAT", {"time_boot_ms": boot_ms, "name": FPS, "value": fps})

    async def _send(self, name: str, fields: dict[str, Any]) -> None:
        # ids 0: MAVSDK fills in sard's own identity; no target: for whoever listens
        message = MavlinkMessage(
            message_name=name,
            system_id=0,
            component_id=0,
            target_system_id=0,
            target_component_id=0,
            fields_json=json.dumps(fields),
        )
        try:
            direct = self._plugin()
            await self.hub.call(
                lambda: direct.send_message(message), timeout_s=self.config.command_timeout_s
            )
        except (LinkDown, MavsdkError, RuntimeError, TimeoutError) as err:
            now = self._clock()
            if now - self._logged_at >= LOG_EVERY_S:
                self._logged_at = now
                log.warning("presence_send_failed", message=name, error=str(err))
            return
        self.sent += 1

    def _plugin(self) -> MavlinkDirectAsync:
        # owned by the hub, as `MavlinkOut`'s plugins are (`TelemetryHub.plugin`)
        system = self.hub.system
        if self._direct is None or self._direct[0] is not system:
            self._direct = (system, self.hub.plugin(MavlinkDirectAsync))
        return self._direct[1]


def computer_status(sample: ComputerSample, wall_s: float) -> dict[str, Any]:
    """ONBOARD_COMPUTER_STATUS fields for ``sample`` (unknowns as MAVLink's unused markers)."""
    cores = list(sample.cpu_percent) + [UINT8_UNUSED] * (MAX_CORES - len(sample.cpu_percent))
    total = UINT8_UNUSED if sample.cpu_total_percent is None else sample.cpu_total_percent
    temps = [max(-128, min(126, t)) for t in sample.temperatures_c]
    temps += [INT8_UNKNOWN] * (MAX_CORES - len(temps))
    uptime_ms = 0 if sample.uptime_s is None else int(1000 * sample.uptime_s) & 0xFFFFFFFF
    return {
        "time_usec": int(wall_s * 1e6),
        "uptime": uptime_ms,
        "type": 0,  # mission computer, primary
        "cpu_cores": cores,
        "cpu_combined": [total] + [UINT8_UNUSED] * 9,  # one 1-s slice, not ten of 100 ms
        "gpu_cores": [UINT8_UNUSED] * 4,
        "gpu_combined": [UINT8_UNUSED] * 10,
        "temperature_board": INT8_UNKNOWN,
        "temperature_core": temps,
        "fan_speed": [0] * 4,
        "ram_usage": sample.ram_used_mib or 0,
        "ram_total": sample.ram_total_mib or 0,
        "storage_type": [0] * 4,
        "storage_usage": [0] * 4,
        "storage_total": [0] * 4,
        "link_type": [0] * 6,
        "link_tx_rate": [0] * 6,
        "link_rx_rate": [0] * 6,
        "link_tx_max": [0] * 6,
        "link_rx_max": [0] * 6,
        "status_flags": 0,
    }
