"""`FakeAutopilot`: the parts of the fake (link, streams, mission, commands, texts, faults)
on one thread, behind the public surface the tests, benchmarks and the demo use.

The parts own their state and know nothing of threads; this class owns the thread, the lock
of the record accessors, and the loop that ticks the streams and dispatches what arrives.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any, Literal

import structlog
from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl.autopilot.camera import CAMERA_COMPONENT, CameraSpec, FakeCamera
from sitl.autopilot.commands import (
    CommandRecord,
    CommandServer,
    ParamValueRecord,
    StreamRequest,
)
from sitl.autopilot.faults import Corruption, CorruptTarget, Faults
from sitl.autopilot.link import Handler, Link
from sitl.autopilot.mission import MissionServer
from sitl.autopilot.peers import ComputerStatusRecord, HeartbeatRecord, NamedValueRecord, PeerLog
from sitl.autopilot.profiles import Profile, boot_rates_hz, check_profile
from sitl.autopilot.statustext import StatusTextLog, StatusTextRecord
from sitl.autopilot.streams import Schedule, Telemetry, default_rates_hz
from sitl.scenario import Scenario, TruePose, pose_at_time

log = structlog.get_logger("sitl.autopilot")

IDLE_POLL_S = 0.02
"""The loop's longest wait for a datagram: the streams' timing resolution."""


async def wait_for(
    predicate: Callable[[], object],
    timeout_s: float,
    what: str,
    *,
    retry_on: tuple[type[Exception], ...] = (),
) -> float:
    """Poll ``predicate`` every 20 ms (the fake is a thread: no event to await); return the
    seconds it took to turn truthy, or raise `TimeoutError` naming ``what``. A predicate that
    raises one of ``retry_on`` (e.g. sard's `PoseUnavailable`) counts as "not yet".
    """
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    for _ in range(max(1, int(timeout_s / 0.02) + 1)):
        try:
            if predicate():
                return loop.time() - t0
        except retry_on:
            pass
        if loop.time() - t0 > timeout_s:
            break
        await asyncio.sleep(0.02)
    raise TimeoutError(f"{what}: not within {timeout_s:g} s")


class FakeAutopilot:
    """A scripted MAVLink autopilot on its own thread; see the `sitl.autopilot` docstring.

    ``scenario``, ``system_id``, ``mission_int``, ``gimbal``, ``gimbal_frame``, ``profile``
    (what streams unasked: ``lab``, everything; ``ardupilot``, nothing until asked;
    ``px4-onboard``, fast and never slowed), ``boot_offset_s`` and ``gimbal_v1`` (the gimbal as
    MOUNT_ORIENTATION, protocol v1, instead of v2's messages) describe the vehicle and are
    read at construction; the fault hooks and test settings (`drop_fraction`, `link_delay_s`,
    `link_jitter_s`, `fail_mission_download`, `mission_item_delay_s`, `command_results`,
    `gcs_request_data_stream`, `gcs_upload_on_download`, `custom_mode`) take effect at once.
    ``camera`` adds a MAVLink camera component (100, `sitl.autopilot.camera`; `set_zoom`).
    """

    def __init__(
        self,
        connect: str = "udpout://127.0.0.1:14540",
        *,
        scenario: Scenario | None = None,
        system_id: int = 1,
        seed: int = 0,
        mission_int: bool = True,
        gimbal: bool = True,
        rate_scale: float = 1.0,
        gimbal_frame: Literal["earth", "vehicle"] | None = None,
        profile: Profile = "lab",
        withheld: frozenset[int] = frozenset(),
        boot_offset_s: float = 30.0,
        gimbal_v1: bool = False,
        camera: CameraSpec | bool = False,
    ) -> None:
        if not 1 <= system_id <= 255:
            raise ValueError(f"system id {system_id}: MAVLink's are 1…255")
        self.scenario = scenario or Scenario()
        self.profile = check_profile(profile, self.scenario.autopilot)
        """What streams unasked and which requests it honours (`sitl.autopilot.profiles`)."""
        self.withheld = withheld
        """Message ids never sent, whatever is asked (a router filtering them out)."""
        self.system_id = system_id
        self.mission_int = mission_int
        self.gimbal = gimbal
        self.gimbal_frame = gimbal_frame or ("vehicle" if profile == "ardupilot" else "earth")
        """GIMBAL_DEVICE_ATTITUDE_STATUS yaw: earth frame (PX4-style) or vehicle frame
        (``YAW_IN_VEHICLE_FRAME``, ArduPilot's follow mode: the ``ardupilot`` profile's)."""
        self.t0 = time.monotonic()  # at scenario time 0: scenario time = monotonic − t0
        self.boot_offset_s = boot_offset_s
        """Booted this long before scenario time 0: ``time_boot_ms`` on no clock sard knows."""
        self.reboots = 0
        mav = mav2.MAVLink(None, srcSystem=system_id, srcComponent=1)
        mav.robust_parsing = True
        self._faults = Faults(seed)
        self._link = Link(connect, mav, self._faults)
        self._schedule = Schedule(
            boot_rates_hz(profile, default_rates_hz(self.scenario.autopilot)),
            rate_scale=rate_scale,
            keep_faster=profile == "px4-onboard",
        )
        self._telemetry = Telemetry(
            mav,
            self.scenario,
            self._faults,
            t0=self.t0,
            gimbal=gimbal,
            gimbal_frame=self.gimbal_frame,
            mission_int=mission_int,
            gimbal_v1=gimbal_v1,
        )
        self._telemetry.boot = self.t0 - boot_offset_s
        self._texts = StatusTextLog()
        self._peers = PeerLog()
        self.misaddressed = 0
        """Messages addressed to another system (``target_system`` ≠ ours and ≠ 0): ignored."""
        spec = camera if isinstance(camera, CameraSpec) else CameraSpec() if camera else None
        self._camera = (
            None
            if spec is None
            else FakeCamera(
                spec,
                self._link.send,
                self.t0,
                pose=lambda now: pose_at_time(self.scenario, now - self.t0),
            )
        )
        self._mission = MissionServer(mav, self._link.send, self.scenario.autopilot)
        self._commands = CommandServer(
            mav,
            self._link.send,
            schedule=self._schedule,
            telemetry=self._telemetry,
            system_id=system_id,
            data_streams=profile == "ardupilot",
            mission=self._mission,
        )
        self._handlers: dict[str, Handler] = {
            **self._texts.handlers(),
            **self._peers.handlers(),
            **self._mission.handlers(),
            **self._commands.handlers(),
        }
        self._lock = threading.Lock()
        self._gcs_seq = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> FakeAutopilot:
        self._link.open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="sitl-fake-autopilot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        self._link.close()

    def __enter__(self) -> FakeAutopilot:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---------------------------------------------------------------- the link
    @property
    def scheme(self) -> str:
        return self._link.scheme

    @property
    def host(self) -> str:
        return self._link.host

    @property
    def port(self) -> int:
        return self._link.port

    @property
    def source_port(self) -> int:
        """The local UDP port the fake sends from (changes on `reboot`)."""
        return self._link.source_port

    @property
    def sent(self) -> int:
        return self._link.sent

    @property
    def dropped(self) -> int:
        """Messages lost "in the air" (drop_fraction, black-hole, silence): the truth for loss."""
        return self._link.dropped

    @property
    def received(self) -> int:
        return self._link.received

    def send_raw(self, data: bytes) -> bool:
        """Send ``data`` as is from the fake's socket to its peer (fuzzing: a garbled radio
        link). False when the socket's buffer is full or there is no peer yet."""
        return self._link.send_raw(data)

    # ---------------------------------------------------------------- the flight
    def scenario_time(self, monotonic: float | None = None) -> float:
        return (time.monotonic() if monotonic is None else monotonic) - self.t0

    def true_pose(self, monotonic: float | None = None) -> TruePose:
        """The pose the fake is flying at ``monotonic`` (default: now), without corruption."""
        return pose_at_time(self.scenario, self.scenario_time(monotonic))

    # ---------------------------------------------------------------- faults
    @property
    def drop_fraction(self) -> float:
        """Fraction of datagrams dropped, in both directions."""
        return self._faults.drop_fraction

    @drop_fraction.setter
    def drop_fraction(self, fraction: float) -> None:
        self._faults.drop_fraction = fraction

    @property
    def link_delay_s(self) -> float:
        """Transport delay of every message the fake sends (s)."""
        return self._link.delay_s

    @link_delay_s.setter
    def link_delay_s(self, delay_s: float) -> None:
        self._link.delay_s = delay_s

    @property
    def link_jitter_s(self) -> float:
        """Up to this much more delay per message, uniformly drawn, order kept (s)."""
        return self._link.jitter_s

    @link_jitter_s.setter
    def link_jitter_s(self, jitter_s: float) -> None:
        self._link.jitter_s = jitter_s

    def pause_heartbeats(self, seconds: float) -> None:
        """Send no HEARTBEAT for ``seconds`` (everything else keeps flowing)."""
        self._faults.pause_heartbeats(seconds)

    def blackhole(self, seconds: float) -> None:
        """Drop every datagram, both ways, for ``seconds``."""
        self._faults.blackhole(seconds)

    def gps_loss(self, seconds: float) -> None:
        """Report no GPS fix and stop GLOBAL_POSITION_INT for ``seconds``."""
        self._faults.gps_loss(seconds)

    def corrupt(self, target: CorruptTarget, kind: Corruption | None) -> None:
        """Send NaN/inf/absurd values in one stream (``None`` restores it)."""
        self._faults.corrupt(target, kind)

    def offset_terrain(self, metres: float) -> None:
        """TERRAIN_REPORT's terrain height off by ``metres`` (a database that disagrees)."""
        self._faults.terrain_offset_m = metres

    def set_rc(self, channel: int, pwm: int) -> None:
        """The pilot moves a switch: RC_CHANNELS' ``channel`` reads ``pwm`` µs from now on."""
        self._faults.rc_pwm[channel] = pwm

    def reboot(self, downtime_s: float = 1.0) -> None:
        """Go silent for ``downtime_s``, then come back from a new source port with a new boot:
        requested rates and an upload in progress are forgotten."""
        with self._lock:
            self._faults.silence(downtime_s)
            self._link.reopen()
            self._telemetry.boot = time.monotonic() + downtime_s
            self._schedule.reset()
            self._mission.abort_upload()
            self._link.heard = False
            self.reboots += 1

    # ---------------------------------------------------------------- test settings
    @property
    def fail_mission_download(self) -> bool:
        """Answer a mission download with MISSION_ACK(DENIED) instead of the items."""
        return self._mission.fail_download

    @fail_mission_download.setter
    def fail_mission_download(self, fail: bool) -> None:
        self._mission.fail_download = fail

    @property
    def mission_item_delay_s(self) -> float:
        """Answer each MISSION_REQUEST_INT this late (a slow radio or a busy autopilot)."""
        return self._mission.item_delay_s

    @mission_item_delay_s.setter
    def mission_item_delay_s(self, delay_s: float) -> None:
        self._mission.item_delay_s = delay_s

    @property
    def command_results(self) -> dict[int, int]:
        """Force a MAV_RESULT for a command id (e.g. DENIED for an ROI): set items of this."""
        return self._commands.results

    def stream_rate_hz(self, msg_id: int) -> float:
        """The rate the fake streams ``msg_id`` at now (0: not at all)."""
        with self._lock:
            period = self._schedule.period_s(msg_id)
        return 1.0 / period if period > 0 else 0.0

    def gcs_request_data_stream(self, stream_id: int, rate_hz: int, *, start: bool = True) -> None:
        """A REQUEST_DATA_STREAM from a ground station on sard's channel (a GCS behind the same
        router): in the ``ardupilot`` profile it resets the group's rates under sard."""
        with self._lock:
            self._commands.request_data_stream(stream_id, rate_hz, start, time.monotonic(), (0, 0))

    def set_mission(self, items: list[dict[str, Any]], current: int = 0) -> None:
        """Replace the stored mission (dicts with MISSION_ITEM_INT field names); the vehicle
        flies to item ``current`` now."""
        with self._lock:
            self._mission.set(items, current)

    @property
    def mission_current(self) -> int:
        """The mission item the vehicle flies to now (MISSION_CURRENT's ``seq``)."""
        with self._lock:
            return self._mission.current_seq

    def gcs_upload_on_download(self, items: list[dict[str, Any]]) -> None:
        """When sard's next mission download ends, a ground station on another link uploads
        ``items`` (no ack reaches sard): what sard must not overwrite."""
        with self._lock:
            self._mission.gcs_upload_on_download = items

    @property
    def gcs_uploads(self) -> list[list[dict[str, Any]]]:
        with self._lock:
            return [list(u) for u in self._mission.gcs_uploads]

    def gcs_send(self, msg: Any) -> bool:
        """Send ``msg`` to sard as a ground station (system 255, component 190) on another
        link would, through this autopilot's routing: how a GCS sets sard's parameters."""
        gcs = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
        with self._lock:
            self._gcs_seq = (self._gcs_seq + 1) % 256
            gcs.seq = self._gcs_seq
        return self._link.send_raw(msg.pack(gcs))

    @property
    def param_values(self) -> list[ParamValueRecord]:
        """PARAM_VALUEs received from sard's components (what a ground station would see)."""
        with self._lock:
            return list(self._commands.param_values)

    @property
    def custom_mode(self) -> int | None:
        """HEARTBEAT ``custom_mode`` forced by a test (a pilot's mode switch); None: the
        scenario's own (`sitl.autopilot.streams.MODES`)."""
        return self._telemetry.custom_mode

    @custom_mode.setter
    def custom_mode(self, mode: int | None) -> None:
        self._telemetry.custom_mode = mode

    def set_zoom(self, zoom: float) -> None:
        """The camera component zooms to ``zoom``× (its FOV narrows; `sitl.autopilot.camera`)."""
        if self._camera is None:
            raise ValueError("no camera component: FakeAutopilot(camera=True)")
        with self._lock:
            self._camera.zoom = zoom

    @property
    def camera_hfov_deg(self) -> float | None:
        """The camera component's field of view now (None: no camera)."""
        with self._lock:
            return None if self._camera is None else self._camera.hfov_deg()

    @property
    def camera_requests(self) -> list[int]:
        """Message ids the camera component was asked for (MAV_CMD_REQUEST_MESSAGE)."""
        with self._lock:
            return [] if self._camera is None else list(self._camera.requests)

    # ---------------------------------------------------------------- records
    @property
    def statustexts(self) -> list[StatusTextRecord]:
        with self._lock:
            return list(self._texts.records)

    @property
    def heartbeats(self) -> list[HeartbeatRecord]:
        """HEARTBEATs received from other components (sard's, a GCS's), with their source."""
        with self._lock:
            return list(self._peers.heartbeats)

    @property
    def named_values(self) -> list[NamedValueRecord]:
        with self._lock:
            return list(self._peers.named_values)

    @property
    def computer_status(self) -> list[ComputerStatusRecord]:
        """ONBOARD_COMPUTER_STATUS messages received."""
        with self._lock:
            return list(self._peers.computer_status)

    @property
    def commands(self) -> list[CommandRecord]:
        with self._lock:
            return list(self._commands.records)

    @property
    def stream_requests(self) -> list[StreamRequest]:
        with self._lock:
            return list(self._commands.stream_requests)

    @property
    def mission(self) -> list[dict[str, Any]]:
        with self._lock:
            return [dict(it) for it in self._mission.items]

    @property
    def uploads(self) -> list[list[dict[str, Any]]]:
        with self._lock:
            return [list(u) for u in self._mission.uploads]

    def record(self) -> dict[str, Any]:
        """Everything recorded, JSON-ready (what ``--record FILE`` writes)."""
        with self._lock:
            return {
                "statustexts": [asdict(s) for s in self._texts.records],
                "commands": [asdict(c) for c in self._commands.records],
                "mission": [dict(it) for it in self._mission.items],
                "mission_uploads": [list(u) for u in self._mission.uploads],
                "params": dict(self._commands.params),
                "heartbeats": [asdict(h) for h in self._peers.heartbeats],
                "named_values": [asdict(v) for v in self._peers.named_values],
                "computer_status": [asdict(c) for c in self._peers.computer_status],
                "misaddressed": self.misaddressed,
                "sent": self.sent,
                "received": self.received,
            }

    # ---------------------------------------------------------------- the thread
    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                self._tick(now)
                next_due = self._schedule.next_due(default=now + IDLE_POLL_S)
                held = self._link.next_held()
                next_due = next_due if held is None else min(next_due, held)
                timeout = max(0.0, next_due - time.monotonic())
                if self._link.wait(min(timeout, IDLE_POLL_S)):
                    for msg, at in self._link.receive():
                        with self._lock:
                            self._handle(msg, at)
            except (OSError, ValueError):
                if self._stop.is_set():
                    break
                time.sleep(0.01)  # socket swapped by reboot() under us
            except Exception:
                log.exception("fake_autopilot_loop_error")
                time.sleep(0.05)

    def _tick(self, now: float) -> None:
        """Close stale texts, move the mission transfers on, send every stream now due."""
        with self._lock:
            self._link.flush(now)
            self._texts.flush(now)
            self._mission.tick(now)
            pose = pose_at_time(self.scenario, now - self.t0)
            if self._camera is not None:
                self._camera.tick(now)
            for msg_id in self._schedule.due(now, connecting=not self._link.heard):
                if msg_id in self.withheld:
                    continue
                msg = self._telemetry.encode(msg_id, pose, now)
                if msg is not None:
                    self._link.send(msg)

    def _handle(self, msg: Any, now: float) -> None:
        """Hand ``msg`` to the part that serves its type, unless it is for another system."""
        target = getattr(msg, "target_system", None)
        if target not in (None, 0, self.system_id):
            self.misaddressed += 1
            return
        if getattr(msg, "target_component", None) == CAMERA_COMPONENT:
            if self._camera is not None and msg.get_type() == "COMMAND_LONG":
                self._camera.command(msg, now, (msg.get_srcSystem(), msg.get_srcComponent()))
            return  # for the camera: the autopilot does not answer it
        handler = self._handlers.get(msg.get_type())
        if handler is not None:
            handler(msg, now, (msg.get_srcSystem(), msg.get_srcComponent()))
