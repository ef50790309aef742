"""`TelemetryHub`: the autopilot link in, through MAVSDK 4's native asyncio binding.

One hub owns one ``Mavsdk`` instance. ``run()`` (a named task in the service's TaskGroup, or
``async with TelemetryHub(cfg) as hub``) connects, waits for the first autopilot, and then runs
one small task per MAVSDK stream whose only job is to stamp each sample and append it to the
ring buffer (`sard.telemetry.buffer`). The pose messages come raw through MavlinkDirect and are
stamped with their sender's ``time_boot_ms`` mapped to `time.monotonic()` (`sard.telemetry.raw`,
`sard.telemetry.clock`); the rest (GPS fix, home, armed, mode…) through the Telemetry plugin,
stamped on arrival. A MAVLink camera's announcements (geometry, zoom, stream URI) are read and
asked for by `camera` (`sard.telemetry.camera_link`). MAVSDK's asyncio generators feed
**unbounded** queues from its own threads, so these tasks must never wait on anything else.

Link loss is not an error: MAVSDK keeps the ``System`` and its subscriptions and resumes them
when heartbeats return (verified in tests/test_link_faults.py, also after a reboot from a new
source port); the hub only reports it through `state()`. What to stream is asked for, checked
and asked for again by `sard.telemetry.streams` (an autopilot may stream nothing until asked).
Blocking MAVSDK calls (stream requests, the `sard.mavlink` commands through `call`) run on
executor threads that cannot be cancelled: the hub waits for them before it destroys MAVSDK.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncGenerator, AsyncIterator, Awaitable, Callable
from typing import Any, TypeVar

import structlog
from mavsdk.asyncio import Mavsdk, System
from mavsdk.asyncio.plugins.gimbal.gimbal import GimbalAsync
from mavsdk.asyncio.plugins.mavlink_direct.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.telemetry.telemetry import TelemetryAsync
from mavsdk.server_component import ServerComponent

from sard.config.camera import Mount
from sard.config.link import TelemetryConfig
from sard.telemetry.buffer import (
    GpsSample,
    Pose,
    PoseBuffer,
    PositionSample,
    Series,
)
from sard.telemetry.camera_link import CameraLink
from sard.telemetry.camera_proto import CameraGeometry
from sard.telemetry.identity import (
    ANNOUNCE_SYSTEM_ID,
    Discovery,
    HeartbeatStatus,
    Identity,
    first_autopilot,
    raw_mavsdk,
)
from sard.telemetry.mavsdk_log import route_mavsdk_logs
from sard.telemetry.owned import Owned, P
from sard.telemetry.raw import SERIES_OF, PoseFeed, Raw, Stamper, parse
from sard.telemetry.seqloss import SequenceLoss
from sard.telemetry.state import LinkDown, LinkState, stream_states
from sard.telemetry.streamlink import StreamLink, open_stream_link
from sard.telemetry.streams import AUTOPILOT_COMPONENT, StreamKeeper, wanted_streams
from sard.telemetry.udplink import UdpLink, is_udp, open_udp_link

log = structlog.get_logger("sard.telemetry")
R = TypeVar("R")
POSE_STREAMS = ("position", "attitude", "gimbal", "gps")
STATE_STREAMS = ("home", "armed", "in_air", "flight_mode", "heading", "euler")
STREAM_GRACE_S = 1.2
"""After a (re)connection, watch what streams unasked this long before asking for anything:
a stream already faster than sard needs (PX4 onboard) is left alone."""


class TelemetryHub:
    """Connects to the autopilot and keeps `pose_at` and `state` current; see the module doc."""

    def __init__(
        self,
        config: TelemetryConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
        mount: Mount = "gimbal",
        terrain: bool = False,
        rc: bool = False,
    ) -> None:
        """``mount`` is ``camera.mount``: on a ``fixed`` mount no gimbal stream is asked for,
        required or used (`PoseBuffer` ``gimbal=False``; one that reports anyway is only seen:
        health's mount check); ``terrain`` (a DEM is set): TERRAIN_REPORT is asked for too; ``rc``
        (an RC marking switch is set): RC_CHANNELS, kept as `rc`."""
        self.config, self.mount = config, mount
        self.wanted = wanted_streams(config, gimbal=mount == "gimbal", terrain=terrain, rc=rc)
        """What the hub asks the autopilot to stream (`sard.telemetry.streams`)."""
        self._rc = rc
        self._clock = clock
        self.buffer = PoseBuffer(
            horizon_s=config.buffer_s,
            staleness_s=config.staleness_s,
            gps_staleness_s=config.gps_staleness_s,
            require_gimbal=config.require_gimbal,
            min_fix_type=config.min_fix_type,
            gimbal=mount == "gimbal",
        )
        self._aux: dict[str, Series[Any]] = {n: Series(n, config.buffer_s) for n in STATE_STREAMS}
        self._system: System | None = None
        self._connected = False
        self._connects = 0
        self._changed_at: float | None = None
        self._connected_evt = asyncio.Event()
        self._armed: bool | None = None
        self._gimbals = 0
        self._armed_evt = asyncio.Event()
        self._reask = True
        self.feed = PoseFeed(self.buffer, Stamper(config.timestamps), config.gimbal_id)
        self.camera = CameraLink(CameraGeometry(config.buffer_s), self.feed.stamper, clock)
        """The MAVLink camera protocol: announced geometry, zoom and stream URI."""
        self._task: asyncio.Task[None] | None = None
        self._done = False
        echo = frozenset({(ANNOUNCE_SYSTEM_ID, config.component_id)})  # sard's announcement's
        self.loss = SequenceLoss(clock=clock, ignore=echo) if config.measure_loss else None
        self._link: UdpLink | StreamLink | None = None
        self.identity: Identity | None = None  # sard's ids on the link, once the autopilot spoke
        self.heartbeat = HeartbeatStatus()  # its ``status``: what sard's heartbeat says
        self._mavsdk: Mavsdk | None = None
        self._owned = Owned()  # calls in flight, plugins: ended before MAVSDK is destroyed
        self.terrain: tuple[float, Raw | None] | None = None  # TERRAIN_REPORT: when, what
        self.rc: tuple[float, Raw | None] | None = None  # RC_CHANNELS: when, what

    # ------------------------------------------------------------------ queries
    def pose_at(self, t: float) -> Pose:
        """The pose at monotonic time ``t``; raises `PoseUnavailable` (with the reason)."""
        return self.buffer.pose_at(t)

    def position_at(self, t: float) -> tuple[PositionSample, float | None]:
        """The vehicle's position (and heading) at ``t`` without a full pose; `PoseUnavailable`."""
        return self.buffer.position_at(t)

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def running(self) -> bool:
        """``async with`` form: the run task is alive (it ends only by cancel or a bad URL)."""
        return self._task is not None and not self._task.done()

    @property
    def armed(self) -> bool | None:
        return self._armed

    @property
    def system(self) -> System:
        """The MAVSDK autopilot system; `LinkDown` before the first heartbeat."""
        if self._system is None or self._done:
            raise LinkDown("no autopilot connected")
        return self._system

    def server_plugin(self, make: Callable[[ServerComponent], P]) -> P:
        """A MAVSDK server plugin (``ParamServerAsync``…) on sard's own component, destroyed
        with MAVSDK; `LinkDown` until `run` has created MAVSDK."""
        if self._mavsdk is None or self._done:
            raise LinkDown("MAVSDK not started")
        # sard's own component (`telemetry.component_id`), whatever MAVSDK's component type;
        # sync: the wrapper's is async
        component = self._mavsdk._mavsdk.server_component_by_id(self.config.component_id)
        if component is None:
            raise LinkDown("MAVSDK has no server component")
        return self._owned.adopt(make(component))

    def plugin(self, make: Callable[[System], P]) -> P:
        """A MAVSDK plugin on the autopilot's `system`, destroyed by the hub before MAVSDK, never
        by the garbage collector (`sard.telemetry.owned`); `LinkDown` before the first heartbeat."""
        return self._owned.adopt(make(self.system))

    def latest_position(self) -> PositionSample | None:
        latest = self.buffer.position.latest()
        return latest[1] if latest else None

    def _series(self) -> dict[str, Series[Any]]:
        return {
            "position": self.buffer.position,
            "attitude": self.buffer.attitude,
            "gimbal": self.buffer.gimbal,
            "gps": self.buffer.gps,
            **self._aux,
        }

    def state(self) -> LinkState:
        now = self._clock()
        streams, stale = stream_states(self._series(), now, {
            "position": self.config.staleness_s,
            "attitude": self.config.staleness_s,
            "gps": self.config.gps_staleness_s,
            **({"gimbal": self.config.staleness_s} if self.buffer.require_gimbal else {}),
        })  # fmt: skip
        gps = self.buffer.gps.latest()
        home = self._aux["home"].latest()
        mode = self._aux["flight_mode"].latest()
        heading = self._aux["heading"].latest()
        in_air = self._aux["in_air"].latest()
        return LinkState(
            url=self.config.connect,
            connected=self._connected,
            fresh=not stale,
            stale=stale,
            gimbals=self._gimbals,
            connects=self._connects,
            since_change_s=None if self._changed_at is None else now - self._changed_at,
            streams=streams,
            armed=self._armed,
            in_air=None if in_air is None else bool(in_air[1]),
            flight_mode=None if mode is None else str(mode[1]),
            fix_type=None if gps is None else gps[1].fix_type,
            satellites=None if gps is None else gps[1].satellites,
            home=None if home is None else home[1],
            heading_deg=None if heading is None else float(heading[1]),
            loss=None if self.loss is None else self.loss.stats(),
            socket=None if self._link is None else self._link.counters(),
            clocks={
                f"{s}/{c}": off
                for (s, c), k in self.feed.stamper.clocks.items()
                if (off := k.offset_s) is not None
            },
            unaligned=self.feed.stamper.unaligned,
        )

    def euler_deg(self) -> tuple[float, float, float] | None:
        """MAVSDK's own (roll, pitch, yaw) degrees from ATTITUDE, for cross-checks and probes."""
        latest = self._aux["euler"].latest()
        return None if latest is None else latest[1]

    # ------------------------------------------------------------------ waiting
    async def wait_connected(self, timeout_s: float | None = None) -> None:
        """Until the first autopilot heartbeat; `LinkDown` after ``timeout`` s."""
        waiter = asyncio.ensure_future(self._connected_evt.wait())
        watch: set[asyncio.Future[Any]] = {waiter}
        if self._task is not None:
            watch.add(self._task)
        try:
            done, _ = await asyncio.wait(watch, timeout=timeout_s, return_when="FIRST_COMPLETED")
        finally:
            waiter.cancel()
        if self._task is not None and self._task in done:
            self._task.result()  # re-raise why run() ended
        if not self._connected_evt.is_set():
            raise LinkDown(f"no autopilot heartbeat on {self.config.connect} within {timeout_s} s")

    async def armed_changes(self) -> AsyncIterator[bool]:
        """Yield the armed state once known, then on every change (for session start/stop)."""
        last: bool | None = None
        while True:
            evt, cur = self._armed_evt, self._armed
            if cur is not None and cur != last:
                last = cur
                yield cur
                continue
            await evt.wait()

    async def wait_armed(self, armed: bool = True, timeout_s: float | None = None) -> None:
        """Until the vehicle's armed state equals ``armed``."""
        async with asyncio.timeout(timeout_s):
            async for state in self.armed_changes():
                if state == armed:
                    return

    # ------------------------------------------------------------------ blocking calls
    async def call(self, fn: Callable[[], Awaitable[R]], *, timeout_s: float | None = None) -> R:
        """Run one blocking MAVSDK call (``lambda: plugin.method(...)``), tracked: it runs to its
        own end even if the caller gives up, and the hub waits for it before destroying MAVSDK."""
        return await self._owned.call(fn, timeout_s=timeout_s)

    # ------------------------------------------------------------------ lifecycle
    async def __aenter__(self) -> TelemetryHub:
        self._task = asyncio.create_task(self.run(), name="telemetry")
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    async def run(self) -> None:
        """Connect and keep the buffer filled until cancelled; see the module docstring."""
        route_mavsdk_logs()
        url = self.config.connect
        mavsdk: Mavsdk | None = None
        try:
            mavsdk = await self._open(url)
            system = await first_autopilot(mavsdk, url, self.config.connect_timeout_s)
            self._mavsdk = mavsdk
            self._system = system
            self._set_connected(True)
            await self._stream_all(system)
        finally:
            self._done = True
            self._set_connected(False, quiet=True)
            try:
                await self._owned.drain()
            finally:
                if self._link is not None:
                    await self._link.aclose()  # no more bytes into MAVSDK once it is gone
                self._owned.destroy_plugins()
                self._mavsdk = None
                if mavsdk is not None:
                    mavsdk.destroy()

    async def _open(self, url: str) -> Mavsdk:
        """sard's own socket (`udplink`) or stream (`streamlink`): frames counted in, MAVSDK's
        bytes out; MAVSDK is made once the autopilot's heartbeat has given the vehicle's
        system id (`identity`)."""
        discovery = Discovery(self.config.component_id)
        opener = open_udp_link if is_udp(url) else open_stream_link
        self._link = link = await opener(url, discovery.receive, self.loss)
        log.info("link_listening", url=url, loss_counter=self.loss is not None)
        identity = await discovery.identity(link.send if url.startswith("udpout") else None)
        self._identify(identity)
        return await raw_mavsdk(link, identity, self.heartbeat, discovery.first)

    def _identify(self, identity: Identity) -> None:
        self.identity = identity
        if self.loss is not None:
            self.loss.ignore(identity.system_id, identity.component_id)  # a router's echo
        log.info("link_identity", url=self.config.connect, identity=str(identity))

    async def _stream_all(self, system: System) -> None:
        # owned: destroyed with sard's other plugins when `run` ends, after the calls in flight
        tel = self._owned.adopt(TelemetryAsync(system))
        direct = self._owned.adopt(MavlinkDirectAsync(system))
        gimbal = self._owned.adopt(GimbalAsync(system))  # its gimbal managers: the mount check
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._watch_connection(system), name="telemetry.link")
            tg.create_task(self._keep_streams(system, direct), name="telemetry.rates")
            tg.create_task(self.camera.run(direct, self.call), name="telemetry.camera")
            streams: list[tuple[str, AsyncGenerator[Any, None], Callable[[float, Any], None]]]
            streams = [(name, direct.subscribe_message(name), self._on_raw) for name in SERIES_OF]
            streams += [
                ("terrain", direct.subscribe_message("TERRAIN_REPORT"), self._on_terrain),
                ("gimbal_list", gimbal.subscribe_gimbal_list(), self._on_gimbal_list),
                ("gps", tel.subscribe_gps_info(), self._on_gps),
                ("home", tel.subscribe_home(), self._on_home),
                ("armed", tel.subscribe_armed(), self._on_armed),
                ("in_air", tel.subscribe_in_air(), self._aux_setter("in_air", bool)),
                ("flight_mode", tel.subscribe_flight_mode(), self._on_mode),
                ("heading", tel.subscribe_heading(), self._on_heading),
                ("euler", tel.subscribe_attitude_euler(), self._on_euler),
            ]
            if self._rc:
                rc = direct.subscribe_message("RC_CHANNELS")
                streams.append(("rc", rc, self._on_rc))
            for name, gen, handler in streams:
                tg.create_task(self._consume(name, gen, handler), name=f"telemetry.{name}")

    async def _consume(
        self, name: str, gen: AsyncGenerator[Any, None], handle: Callable[[float, Any], None]
    ) -> None:
        async with contextlib.aclosing(gen) as samples:
            async for sample in samples:
                handle(self._clock(), sample)

    async def _watch_connection(self, system: System) -> None:
        async with contextlib.aclosing(system.is_connected_state()) as states:
            async for connected in states:
                self._set_connected(bool(connected))

    async def _keep_streams(self, system: System, direct: MavlinkDirectAsync) -> None:
        """Ask for what a pose and health need (`sard.telemetry.streams`), once a second, from
        `STREAM_GRACE_S` after each (re)connection: first see what streams unasked."""
        target = await system.get_system_id()
        keeper = StreamKeeper(self.wanted, self, direct, self.call, target)
        while True:
            now = self._clock()
            settled = self._changed_at is not None and now - self._changed_at >= STREAM_GRACE_S
            if self._connected and settled:
                if self._reask:
                    self._reask = False
                    keeper.reset()
                await keeper.check(now)
            await asyncio.sleep(1.0 if settled else 0.2)  # the first check soon after the grace

    # `Rates` for the keeper
    def age_s(self, series: str) -> float | None:
        latest = self._series()[series].latest()
        return None if latest is None else self._clock() - latest[0]

    def rate_hz(self, series: str, window_s: float) -> float:
        """Samples per second, corrected for the packet loss measured on the link: what the
        autopilot sends, so a lossy link does not read as a slow stream to be asked again."""
        rate = self._series()[series].rate_hz(self._clock(), window_s)
        lost = None if self.loss is None else self.loss.stats().window_loss
        return rate / (1.0 - lost) if lost is not None and lost < 0.9 else rate

    def _set_connected(self, connected: bool, *, quiet: bool = False) -> None:
        if connected == self._connected:
            return
        self._connected = connected
        self._changed_at = self._clock()
        if connected:
            self._connects += 1
            self._connected_evt.set()
            self._reask = True
        if not quiet:  # a lost autopilot is a warning (no pose, no STATUSTEXT); its return not
            emit = log.info if connected else log.warning
            emit("link_up" if connected else "link_down", url=self.config.connect,
                 connects=self._connects)  # fmt: skip

    # ------------------------------------------------------------------ handlers
    def _on_raw(self, t: float, msg: Any) -> None:
        """A pose message from MavlinkDirect (`sard.telemetry.raw.PoseFeed`)."""
        name = str(msg.message_name)
        raw = parse(name, msg.system_id, msg.component_id, msg.fields_json)
        if raw is not None and self.feed.take(raw, t):
            return
        series = self._series()[SERIES_OF.get(name, "position")]
        if raw is None:
            series.reject()  # unreadable JSON; take() counts the corrupt values itself
        log.warning("telemetry_rejected", stream=series.name, message=name, total=series.rejected)

    def _on_terrain(self, t: float, m: Any) -> None:  # `sard.service.terrain` reads it
        self.terrain = (t, parse(str(m.message_name), m.system_id, m.component_id, m.fields_json))

    def _on_rc(self, t: float, m: Any) -> None:  # `sard.mavlink.rcswitch` reads it
        if int(m.component_id) == AUTOPILOT_COMPONENT:  # the receiver's, not another's claim
            self.rc = (t, parse(str(m.message_name), m.system_id, m.component_id, m.fields_json))

    def _on_gimbal_list(self, _t: float, found: Any) -> None:
        """MAVSDK discovers gimbal managers (GIMBAL_MANAGER_INFORMATION) by itself; a fixed mount
        reads no gimbal, but health says when one is there (`sard.service.health`)."""
        self._gimbals = len(found.gimbals)

    def _on_gps(self, t: float, g: Any) -> None:
        self.buffer.add_gps(t, GpsSample(int(g.fix_type), int(g.num_satellites)))

    def _on_home(self, t: float, h: Any) -> None:
        home = (float(h.latitude_deg), float(h.longitude_deg), float(h.absolute_altitude_m))
        if all(math.isfinite(v) for v in home):
            self._aux["home"].append(t, home)
        else:
            self._aux["home"].reject()

    def _on_armed(self, t: float, armed: Any) -> None:
        self._aux["armed"].append(t, bool(armed))
        if bool(armed) != self._armed:
            self._armed = bool(armed)
            log.info("vehicle_armed" if armed else "vehicle_disarmed")
            old, self._armed_evt = self._armed_evt, asyncio.Event()
            old.set()

    def _on_mode(self, t: float, mode: Any) -> None:
        self._aux["flight_mode"].append(t, getattr(mode, "name", str(mode)))

    def _on_heading(self, t: float, h: Any) -> None:
        value = float(h.heading_deg)
        if math.isfinite(value):
            self._aux["heading"].append(t, value)
        else:
            self._aux["heading"].reject()

    def _on_euler(self, t: float, e: Any) -> None:
        value = (float(e.roll_deg), float(e.pitch_deg), float(e.yaw_deg))
        if all(math.isfinite(v) for v in value):
            self._aux["euler"].append(t, value)
        else:
            self._aux["euler"].reject()

    def _aux_setter(self, name: str, cast: Callable[[Any], Any]) -> Callable[[float, Any], None]:
        def handle(t: float, value: Any) -> None:
            self._aux[name].append(t, cast(value))

        return handle
