"""sard's runtime settings as MAVLink parameters of its own component (the PARAM protocol).

A ground station lists, reads and sets them like an autopilot's (QGroundControl's parameter
editor for component 191, MAVProxy's ``param set SARD_MARK 1``): MAVSDK's ``param_server``
plugin on sard's server component answers PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET
with PARAM_VALUE. Every parameter is a REAL32 (an INT32 would read differently in the bytewise
and the C-cast encodings, and ground stations disagree on which to use) with bounds
(`PARAMS`); a PARAM_SET outside them, or a fraction for a switch, is refused: MAVSDK has already
stored and echoed the value, so the old one is provided again, which sends a PARAM_VALUE with it
(the ground station shows the value in force), and the refusal is logged and counted.

`RuntimeSettings` is what the rest of sard reads; it holds the configured values until a ground
station changes one, and forgets changes at restart (nothing is written to disk).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass

import structlog
from mavsdk.asyncio.plugins.param_server.param_server import ParamServerAsync
from mavsdk.plugins.param_server import ParamServerError

from sard.telemetry.hub import TelemetryHub
from sard.telemetry.state import LinkDown

log = structlog.get_logger("sard.mavlink")

RETRY_S = 0.5
"""Until MAVSDK is up (the hub creates it), look again this often for sard's component."""


@dataclass(frozen=True, slots=True)
class ParamSpec:
    name: str
    """At most 16 characters (PARAM_VALUE's ``param_id``)."""
    lo: float
    hi: float
    switch: bool
    """0 or 1 only."""
    doc: str


PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("SARD_MARK", 0.0, 1.0, True, "the operator's marking switch (1: sard may mark)"),
    ParamSpec("SARD_STXT", 0.0, 1.0, True, "person reports by STATUSTEXT (0: none)"),
    ParamSpec("SARD_THRESH", 0.05, 1.0, False, "the detector's score threshold"),
)
"""Every parameter sard serves, with the values a PARAM_SET may set."""


class RuntimeSettings:
    """The values in force, by parameter name; starts from the configuration."""

    def __init__(self, *, mark: bool, statustext: bool, threshold: float) -> None:
        self.values: dict[str, float] = {
            "SARD_MARK": float(mark),
            "SARD_STXT": float(statustext),
            "SARD_THRESH": min(max(threshold, 0.05), 1.0),
        }

    @property
    def mark(self) -> bool:
        return self.values["SARD_MARK"] >= 0.5

    @property
    def statustext(self) -> bool:
        return self.values["SARD_STXT"] >= 0.5

    @property
    def threshold(self) -> float:
        return self.values["SARD_THRESH"]


def refusal(spec: ParamSpec, value: float) -> str | None:
    """Why ``value`` may not be set (None: it may)."""
    if not math.isfinite(value) or not spec.lo <= value <= spec.hi:
        return f"{spec.name} {value:g} outside {spec.lo:g}…{spec.hi:g}"
    if spec.switch and value not in (0.0, 1.0):
        return f"{spec.name} {value:g}: 0 or 1"
    return None


class ParamService:
    """Serves `PARAMS` from ``settings`` on sard's component for as long as `run` runs."""

    def __init__(
        self,
        hub: TelemetryHub,
        settings: RuntimeSettings,
        *,
        on_refused: Callable[[str], None] = lambda _name: None,
    ) -> None:
        self.hub = hub
        self.settings = settings
        self._on_refused = on_refused
        self._specs = {p.name: p for p in PARAMS}
        self.refused = 0
        self.ready = asyncio.Event()
        """Set once every parameter is provided (a ground station can read them)."""

    async def run(self) -> None:
        """Serve until cancelled. A failure of MAVSDK's parameter server is logged and ends
        this task only: the settings keep their values, the rest of sard runs on."""
        try:
            server = await self._server()
            # the plain PARAM protocol of ground stations, not the extended one of cameras
            await self.hub.call(lambda: server.set_protocol(False))
            for name, value in self.settings.values.items():
                await self._provide(server, name, value)
            self.ready.set()
            log.info("params_served", params=dict(self.settings.values))
            async with contextlib.aclosing(server.subscribe_changed_param_float()) as changes:
                async for param in changes:
                    await self._changed(server, str(param.name), float(param.value))
        except (ParamServerError, ValueError, RuntimeError) as err:
            log.warning("params_failed", error=f"{type(err).__name__}: {err}")

    async def _server(self) -> ParamServerAsync:
        while True:
            try:
                return self.hub.server_plugin(ParamServerAsync)
            except LinkDown:
                await asyncio.sleep(RETRY_S)

    async def _changed(self, server: ParamServerAsync, name: str, value: float) -> None:
        spec = self._specs.get(name)
        if spec is None:
            return
        old = self.settings.values[name]
        if value == old:
            return  # our own provide of a refused value's predecessor, or a repeated set
        why = refusal(spec, value)
        if why is None:
            self.settings.values[name] = value
            log.info("param_set", param=name, value=value, was=old)
            return
        self.refused += 1
        self._on_refused(name)
        log.warning("param_set_refused", param=name, value=value, kept=old, reason=why)
        await self._provide(server, name, old)  # tells the ground station what holds

    async def _provide(self, server: ParamServerAsync, name: str, value: float) -> None:
        """Provide (or change) one parameter; MAVSDK sends its PARAM_VALUE. Through the hub,
        which waits for the call before it destroys MAVSDK."""
        await self.hub.call(lambda: server.provide_param_float(name, value))
