"""A fake quadrotor autopilot that speaks real MAVLink 2 over UDP (pymavlink), for tests and demos.

``python -m sitl.fake_autopilot --connect udpout://127.0.0.1:14540 [--scenario FILE]
[--record FILE]`` flies a scripted scenario (`sitl.scenario`) and streams what an ArduPilot- or
PX4-flavoured copter streams: HEARTBEAT (component 1), GLOBAL_POSITION_INT, ATTITUDE,
ATTITUDE_QUATERNION (ArduPilot flavour: only once a rate is requested), GPS_RAW_INT,
SYS_STATUS, EXTENDED_SYS_STATE, HOME_POSITION, and gimbal protocol v2 (GIMBAL_MANAGER_STATUS,
GIMBAL_DEVICE_ATTITUDE_STATUS; GIMBAL_MANAGER_INFORMATION, GIMBAL_DEVICE_INFORMATION and
AUTOPILOT_VERSION with MISSION_INT on request). It answers COMMAND_LONG/COMMAND_INT with
COMMAND_ACK, the mission protocol (upload, download, clear), parameters and TIMESYNC, and records
every STATUSTEXT (chunks reassembled), command and mission upload.

Tests import `FakeAutopilot`: a thread-owning object with ``start()``/``stop()`` (or ``with``),
fault hooks (`pause_heartbeats`, `blackhole`, `drop_fraction`, `reboot`, `gps_loss`, `corrupt`,
`fail_mission_download`) and thread-safe record accessors.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import random
import select
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl.scenario import Scenario, TruePose, load_scenario, pose_at_time

log = logging.getLogger("sitl.fake_autopilot")

Corruption = Literal["nan", "inf", "absurd"]
CorruptTarget = Literal["attitude", "position", "gimbal"]

MISSION_ITEM_KEYS = (
    "frame", "command", "current", "autocontinue", "param1", "param2", "param3", "param4",
    "x", "y", "z", "mission_type",
)  # fmt: skip
"""The MISSION_ITEM_INT fields the fake stores and records."""

GIMBAL_DEVICE_ID = 1
"""ArduPilot-style: the autopilot (component 1) is the gimbal manager of a non-MAVLink gimbal 1."""

# message id → (stream name, default rate Hz for ardupilot, for px4)
STREAMS: dict[int, tuple[str, float, float]] = {
    mav2.MAVLINK_MSG_ID_HEARTBEAT: ("heartbeat", 1.0, 1.0),
    mav2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: ("global_position_int", 10.0, 10.0),
    mav2.MAVLINK_MSG_ID_ATTITUDE: ("attitude", 10.0, 10.0),
    mav2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: ("attitude_quaternion", 0.0, 10.0),
    mav2.MAVLINK_MSG_ID_GPS_RAW_INT: ("gps_raw_int", 5.0, 5.0),
    mav2.MAVLINK_MSG_ID_SYS_STATUS: ("sys_status", 1.0, 1.0),
    mav2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: ("extended_sys_state", 2.0, 2.0),
    mav2.MAVLINK_MSG_ID_HOME_POSITION: ("home_position", 0.5, 0.5),
    mav2.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS: ("gimbal_manager_status", 1.0, 1.0),
    mav2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS: (
        "gimbal_device_attitude_status",
        10.0,
        10.0,
    ),
}

CAPABILITIES = (
    mav2.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mav2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mav2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mav2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)

# (unarmed, armed hover, armed survey) custom modes; PX4 packs main mode << 16 | sub mode << 24.
MODES = {
    "ardupilot": (0, 5, 3),  # STABILIZE, LOITER, AUTO
    "px4": (3 << 16, (4 << 16) | (3 << 24), (4 << 16) | (4 << 24)),  # POSCTL, HOLD, MISSION
}


@dataclass
class StatusTextRecord:
    t: float
    severity: int
    text: str
    id: int
    chunks: list[str]
    source: tuple[int, int]
    t_first: float = float("nan")
    """When the first chunk arrived (`t` is the last chunk's time)."""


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
class _Upload:
    count: int
    items: list[dict[str, Any]] = field(default_factory=list)
    last_rx: float = 0.0
    last_req: float = 0.0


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


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now (one per test)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _parse_url(url: str) -> tuple[str, str, int]:
    for scheme in ("udpout", "udpin"):
        for sep in ("://", ":"):
            prefix = scheme + sep
            if url.startswith(prefix):
                host, _, port = url[len(prefix) :].rpartition(":")
                if not port.isdigit():
                    break
                return scheme, host or "127.0.0.1", int(port)
    raise ValueError(f"unsupported connection {url!r}: use udpout://HOST:PORT or udpin://HOST:PORT")


def _quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX (yaw, pitch, roll) radians → (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


class FakeAutopilot:
    """A scripted MAVLink autopilot on its own thread; see the module docstring."""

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
        gimbal_frame: Literal["earth", "vehicle"] = "earth",
    ) -> None:
        self.scheme, self.host, self.port = _parse_url(connect)
        self.scenario = scenario or Scenario()
        self.system_id = system_id
        self.mission_int = mission_int
        self.gimbal = gimbal
        self.gimbal_frame = gimbal_frame
        """GIMBAL_DEVICE_ATTITUDE_STATUS yaw: in the earth frame (PX4-style) or relative to the
        vehicle's heading (``YAW_IN_VEHICLE_FRAME``, ArduPilot-style follow mode)."""
        self._rng = random.Random(seed)
        self._mav = mav2.MAVLink(None, srcSystem=system_id, srcComponent=1)
        self._seqs: dict[int, int] = {}
        self._mav.robust_parsing = True
        px4 = self.scenario.autopilot == "px4"
        self._period: dict[int, float] = {}
        for msg_id, (_, hz_ardupilot, hz_px4) in STREAMS.items():
            hz = (
                (hz_px4 if px4 else hz_ardupilot) * rate_scale
                if msg_id != mav2.MAVLINK_MSG_ID_HEARTBEAT
                else 1.0
            )
            self._period[msg_id] = 1.0 / hz if hz > 0 else 0.0
        self._default_period = dict(self._period)
        self._due: dict[int, float] = {}
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._sock: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self.t0 = time.monotonic()
        """`time.monotonic()` at scenario time 0: scenario time = monotonic − t0."""
        self._boot = self.t0
        # faults
        self.drop_fraction = 0.0
        """Fraction of datagrams dropped, in both directions."""
        self.fail_mission_download = False
        self.mission_item_delay_s = 0.0
        """Answer each MISSION_REQUEST_INT this late (a slow radio or a busy autopilot)."""
        self._later: list[tuple[float, Any]] = []
        """Answer a mission download with MISSION_ACK(DENIED) instead of the items."""
        self.command_results: dict[int, int] = {}
        """Force a MAV_RESULT for a command id (e.g. DENIED for an ROI)."""
        self._hb_paused_until = 0.0
        self._blackhole_until = 0.0
        self._gps_lost_until = 0.0
        self._silent_until = 0.0
        self._corrupt: dict[str, Corruption] = {}
        # records
        self._statustexts: list[StatusTextRecord] = []
        self._partial: dict[tuple[int, int, int], StatusTextRecord] = {}
        self._commands: list[CommandRecord] = []
        self._mission: list[dict[str, Any]] = []
        self._uploads: list[list[dict[str, Any]]] = []
        self._upload: _Upload | None = None
        self._upload_src: tuple[int, int] = (0, 0)
        self._params: dict[str, float] = {"SYSID_THISMAV": float(system_id), "MNT1_TYPE": 6.0}
        self._heard = False
        self.sent = 0
        self.dropped = 0
        """Messages lost "in the air" (drop_fraction, black-hole, silence): the truth for loss."""
        self.received = 0
        self.reboots = 0

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> FakeAutopilot:
        self._open_socket()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="sitl-fake-autopilot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> FakeAutopilot:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def source_port(self) -> int:
        """The local UDP port the fake sends from (changes on `reboot`)."""
        sock = self._sock
        return sock.getsockname()[1] if sock is not None else 0

    def scenario_time(self, monotonic: float | None = None) -> float:
        return (time.monotonic() if monotonic is None else monotonic) - self.t0

    def true_pose(self, monotonic: float | None = None) -> TruePose:
        """The pose the fake is flying at ``monotonic`` (default: now), without corruption."""
        return pose_at_time(self.scenario, self.scenario_time(monotonic))

    # ---------------------------------------------------------------- faults
    def pause_heartbeats(self, seconds: float) -> None:
        """Send no HEARTBEAT for ``seconds`` (everything else keeps flowing)."""
        self._hb_paused_until = time.monotonic() + seconds

    def blackhole(self, seconds: float) -> None:
        """Drop every datagram, both ways, for ``seconds``."""
        self._blackhole_until = time.monotonic() + seconds

    def gps_loss(self, seconds: float) -> None:
        """Report no GPS fix and stop GLOBAL_POSITION_INT for ``seconds``."""
        self._gps_lost_until = time.monotonic() + seconds

    def corrupt(self, target: CorruptTarget, kind: Corruption | None) -> None:
        """Send NaN/inf/absurd values in one stream (``None`` restores it)."""
        if kind is None:
            self._corrupt.pop(target, None)
        else:
            self._corrupt[target] = kind

    def reboot(self, downtime_s: float = 1.0) -> None:
        """Go silent for ``downtime_s``, then come back from a new source port with a new boot."""
        with self._lock:
            self._silent_until = time.monotonic() + downtime_s
            old, self._sock = self._sock, None
            if old is not None:
                old.close()
            self._open_socket()
            self._boot = time.monotonic() + downtime_s
            self._period = dict(self._default_period)
            self._upload = None
            self._heard = False
            self.reboots += 1

    def set_mission(self, items: list[dict[str, Any]]) -> None:
        """Replace the stored mission (dicts with MISSION_ITEM_INT field names)."""
        with self._lock:
            self._mission = [self._item(i, it) for i, it in enumerate(items)]

    # ---------------------------------------------------------------- records
    @property
    def statustexts(self) -> list[StatusTextRecord]:
        with self._lock:
            return list(self._statustexts)

    @property
    def commands(self) -> list[CommandRecord]:
        with self._lock:
            return list(self._commands)

    @property
    def mission(self) -> list[dict[str, Any]]:
        with self._lock:
            return [dict(it) for it in self._mission]

    @property
    def uploads(self) -> list[list[dict[str, Any]]]:
        with self._lock:
            return [list(u) for u in self._uploads]

    def record(self) -> dict[str, Any]:
        """Everything recorded, JSON-ready (what ``--record FILE`` writes)."""
        with self._lock:
            return {
                "statustexts": [asdict(s) for s in self._statustexts],
                "commands": [asdict(c) for c in self._commands],
                "mission": [dict(it) for it in self._mission],
                "mission_uploads": [list(u) for u in self._uploads],
                "params": dict(self._params),
                "sent": self.sent,
                "received": self.received,
            }

    # ---------------------------------------------------------------- I/O
    def _open_socket(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if self.scheme == "udpin":
            sock.bind((self.host, self.port))
            self._peer = None
        else:
            sock.bind((self.host, 0))
            self._peer = (self.host, self.port)
        sock.setblocking(False)
        self._sock = sock

    def _lost(self, now: float) -> bool:
        if now < self._blackhole_until or now < self._silent_until:
            return True
        return self.drop_fraction > 0 and self._rng.random() < self.drop_fraction

    def send_raw(self, data: bytes) -> bool:
        """Send ``data`` as is from the fake's socket to its peer (fuzzing: a garbled radio
        link). False when the socket's buffer is full or there is no peer yet."""
        sock, peer = self._sock, self._peer
        if sock is None or peer is None:
            return False
        try:
            sock.sendto(data, peer)
        except OSError:  # BlockingIOError included
            return False
        return True

    def _send(self, msg: Any, src_comp: int = 1) -> None:
        now = time.monotonic()
        sock, peer = self._sock, self._peer
        if sock is None or peer is None:
            return
        # One sequence counter per component, advanced for every message sent "into the air",
        # lost or not: a receiver counts the gaps as loss, as it would from a real autopilot.
        seq = self._seqs.get(src_comp, 0)
        self._seqs[src_comp] = (seq + 1) % 256
        if self._lost(now):
            self.dropped += 1
            return
        self._mav.srcComponent = src_comp
        self._mav.seq = seq
        data = msg.pack(self._mav)
        try:
            sock.sendto(data, peer)
            self.sent += 1
        except OSError:
            pass  # nobody listening yet (ECONNREFUSED on loopback): like a radio into the void

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                self._tick(now)
                timeout = max(0.0, min(self._due.values(), default=now + 0.02) - time.monotonic())
                sock = self._sock
                if sock is None:
                    time.sleep(0.01)
                    continue
                ready, _, _ = select.select([sock], [], [], min(timeout, 0.02))
                if ready:
                    self._receive(sock)
            except (OSError, ValueError):
                if self._stop.is_set():
                    break
                time.sleep(0.01)  # socket swapped by reboot() under us
            except Exception:
                log.exception("fake autopilot loop error")
                time.sleep(0.05)

    def _receive(self, sock: socket.socket) -> None:
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except BlockingIOError:
                return
            now = time.monotonic()
            if self._lost(now):
                continue
            if self.scheme == "udpin":
                self._peer = addr
            try:
                msgs = self._mav.parse_buffer(data) or []
            except mav2.MAVError:
                continue
            for msg in msgs:
                self.received += 1
                self._heard = True
                with self._lock:
                    self._handle(msg, now)

    # ---------------------------------------------------------------- streaming
    def _tick(self, now: float) -> None:
        with self._lock:
            self._flush_statustexts(now)
            self._upload_retry(now)
            ripe = [m for t, m in self._later if t <= now]
            self._later = [(t, m) for t, m in self._later if t > now]
            for msg in ripe:
                self._send(msg)
            pose = pose_at_time(self.scenario, now - self.t0)
            for msg_id, period in self._period.items():
                if period <= 0:
                    continue
                due = self._due.get(msg_id, now)
                if now < due:
                    continue
                step = period
                if msg_id == mav2.MAVLINK_MSG_ID_HEARTBEAT and not self._heard:
                    step = min(period, 0.25)  # until a GCS answers: connect fast in tests
                self._due[msg_id] = due + step if now - due < step else now + step
                self._stream(msg_id, pose, now)
            for msg_id in [m for m, p in self._period.items() if p <= 0]:
                self._due.pop(msg_id, None)

    def _boot_ms(self, now: float) -> int:
        return max(0, int((now - self._boot) * 1000)) & 0xFFFFFFFF

    def _stream(self, msg_id: int, p: TruePose, now: float) -> None:
        m = self._mav
        boot_ms = self._boot_ms(now)
        gps_ok = now >= self._gps_lost_until
        if msg_id == mav2.MAVLINK_MSG_ID_HEARTBEAT:
            if now < self._hb_paused_until:
                return
            self._send(self._heartbeat(p))
        elif msg_id == mav2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if not gps_ok:
                return
            lat, lon = round(p.lat_deg * 1e7), round(p.lon_deg * 1e7)
            if "position" in self._corrupt:
                lat, lon = 950_000_000, 1_900_000_000  # 95°, 190°: impossible
            self._send(
                m.global_position_int_encode(
                    boot_ms,
                    lat,
                    lon,
                    int(p.alt_amsl_m * 1000),
                    int(p.alt_rel_m * 1000),
                    int(p.vn_m_s * 100),
                    int(p.ve_m_s * 100),
                    int(p.vd_m_s * 100),
                    int(p.yaw_deg * 100) % 36000,
                )
            )
        elif msg_id in (mav2.MAVLINK_MSG_ID_ATTITUDE, mav2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            r, pi, y = (math.radians(v) for v in (p.roll_deg, p.pitch_deg, p.yaw_deg))
            y = math.atan2(math.sin(y), math.cos(y))
            q: tuple[float, ...] = _quat_from_euler(r, pi, y)
            bad = self._bad("attitude")
            if bad is not None:
                r = pi = y = bad
                q = (bad, bad, bad, bad) if math.isfinite(bad) is False else (3.0, 0.0, 0.0, 0.0)
            if msg_id == mav2.MAVLINK_MSG_ID_ATTITUDE:
                self._send(m.attitude_encode(boot_ms, r, pi, y, 0.0, 0.0, 0.0))
            else:
                self._send(m.attitude_quaternion_encode(boot_ms, *q, 0.0, 0.0, 0.0))
        elif msg_id == mav2.MAVLINK_MSG_ID_GPS_RAW_INT:
            fix, sats = (3, 14) if gps_ok else (1, 0)
            self._send(
                m.gps_raw_int_encode(
                    int((now - self.t0) * 1e6),
                    fix,
                    int(p.lat_deg * 1e7) if gps_ok else 0,
                    int(p.lon_deg * 1e7) if gps_ok else 0,
                    int(p.alt_amsl_m * 1000),
                    80,
                    120,
                    int(math.hypot(p.vn_m_s, p.ve_m_s) * 100),
                    int(p.yaw_deg * 100) % 36000,
                    sats,
                )
            )
        elif msg_id == mav2.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = 0x3FFFFFFF
            self._send(
                m.sys_status_encode(
                    sensors, sensors, sensors, 150, 15800, 1200, 87, 0, 0, 0, 0, 0, 0
                )
            )
        elif msg_id == mav2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            landed = mav2.MAV_LANDED_STATE_IN_AIR if p.in_air else mav2.MAV_LANDED_STATE_ON_GROUND
            self._send(m.extended_sys_state_encode(mav2.MAV_VTOL_STATE_UNDEFINED, landed))
        elif msg_id == mav2.MAVLINK_MSG_ID_HOME_POSITION:
            self._send(self._home())
        elif msg_id == mav2.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS:
            if self.gimbal:
                self._send(m.gimbal_manager_status_encode(boot_ms, 0, GIMBAL_DEVICE_ID, 0, 0, 0, 0))
        elif msg_id == mav2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS and self.gimbal:
            delta_yaw = math.radians(((p.gimbal_yaw_deg - p.yaw_deg + 180) % 360) - 180)
            earth = self.gimbal_frame == "earth"
            gq: tuple[float, ...] = _quat_from_euler(
                math.radians(p.gimbal_roll_deg),
                math.radians(p.gimbal_pitch_deg),
                math.radians(p.gimbal_yaw_deg) if earth else delta_yaw,
            )
            bad = self._bad("gimbal")
            if bad is not None:
                gq = (bad,) * 4 if not math.isfinite(bad) else (3.0, 0.0, 0.0, 0.0)
            self._send(
                m.gimbal_device_attitude_status_encode(
                    0,
                    0,
                    boot_ms,
                    mav2.GIMBAL_DEVICE_FLAGS_ROLL_LOCK
                    | mav2.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
                    | (mav2.GIMBAL_DEVICE_FLAGS_YAW_LOCK if earth else 0)
                    | (
                        mav2.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME
                        if earth
                        else mav2.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
                    ),
                    gq,
                    0.0,
                    0.0,
                    0.0,
                    0,
                    delta_yaw,
                    0.0,
                    GIMBAL_DEVICE_ID,
                )
            )

    def _bad(self, target: str) -> float | None:
        kind = self._corrupt.get(target)
        if kind is None:
            return None
        return {"nan": math.nan, "inf": math.inf, "absurd": 1e6}[kind]

    def _heartbeat(self, p: TruePose) -> Any:
        flavour = self.scenario.autopilot
        unarmed, hover, survey = MODES[flavour]
        custom = (
            unarmed
            if not p.armed
            else (hover if self.scenario.flight.pattern == "hover" else survey)
        )
        base = mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if p.armed:
            base |= mav2.MAV_MODE_FLAG_SAFETY_ARMED
        autopilot = (
            mav2.MAV_AUTOPILOT_ARDUPILOTMEGA if flavour == "ardupilot" else mav2.MAV_AUTOPILOT_PX4
        )
        status = mav2.MAV_STATE_ACTIVE if p.armed else mav2.MAV_STATE_STANDBY
        return self._mav.heartbeat_encode(mav2.MAV_TYPE_QUADROTOR, autopilot, base, custom, status)

    def _home(self) -> Any:
        o = self.scenario.origin
        return self._mav.home_position_encode(
            int(o.lat_deg * 1e7),
            int(o.lon_deg * 1e7),
            int(o.alt_amsl_m * 1000),
            0.0,
            0.0,
            0.0,
            (1.0, 0.0, 0.0, 0.0),
            0.0,
            0.0,
            0.0,
        )

    # ---------------------------------------------------------------- handling
    def _handle(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        target = getattr(msg, "target_system", None)
        if target not in (None, 0, self.system_id):
            return
        handler: Callable[[Any, float, tuple[int, int]], None] | None = getattr(
            self, f"_on_{kind.lower()}", None
        )
        if handler is not None:
            handler(msg, now, src)

    def _on_statustext(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
        text = text.rstrip("\x00")
        if msg.id == 0:
            self._statustexts.append(StatusTextRecord(now, msg.severity, text, 0, [text], src, now))
            return
        key = (src[0], src[1], msg.id)
        rec = self._partial.get(key)
        if rec is None:
            rec = self._partial[key] = StatusTextRecord(now, msg.severity, "", msg.id, [], src, now)
        if msg.chunk_seq == len(rec.chunks):
            rec.chunks.append(text)
            rec.t = now
        if len(text) < 50:
            rec.text = "".join(rec.chunks)
            self._statustexts.append(self._partial.pop(key))

    def _flush_statustexts(self, now: float) -> None:
        for key, rec in list(self._partial.items()):
            if now - rec.t > 0.5:
                rec.text = "".join(rec.chunks)
                self._statustexts.append(self._partial.pop(key))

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
        m = self._mav
        result = mav2.MAV_RESULT_ACCEPTED
        replies: list[Any] = []
        if cmd == mav2.MAV_CMD_REQUEST_MESSAGE:
            reply = self._requested(int(params[0]), now)
            if reply is None:
                result = mav2.MAV_RESULT_UNSUPPORTED
            else:
                replies.append(reply)
        elif cmd == mav2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            replies.append(self._requested(mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now))
        elif cmd == mav2.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = int(params[0]), params[1]
            if msg_id in self._period and msg_id != mav2.MAVLINK_MSG_ID_HEARTBEAT:
                if interval == 0:
                    self._period[msg_id] = self._default_period[msg_id]
                else:
                    self._period[msg_id] = interval / 1e6 if interval > 0 else 0.0
            else:
                result = mav2.MAV_RESULT_UNSUPPORTED
        elif cmd in (
            mav2.MAV_CMD_DO_SET_ROI_LOCATION,
            mav2.MAV_CMD_COMPONENT_ARM_DISARM,
            mav2.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
            mav2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
            mav2.MAV_CMD_DO_SET_MODE,
            mav2.MAV_CMD_DO_REPOSITION,
            mav2.MAV_CMD_NAV_LOITER_UNLIM,
        ):
            pass
        else:
            result = mav2.MAV_RESULT_UNSUPPORTED
        result = self.command_results.get(cmd, result)
        self._commands.append(CommandRecord(now, cmd, kind, params, frame, src, result))
        self._send(m.command_ack_encode(cmd, result, 0, 0, src[0], src[1]))
        for reply in replies:
            self._send(reply)

    def _requested(self, msg_id: int, now: float) -> Any | None:
        m = self._mav
        boot_ms = self._boot_ms(now)
        if msg_id == mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (
                CAPABILITIES
                if self.mission_int
                else CAPABILITIES & ~(mav2.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
            )
            return m.autopilot_version_encode(
                caps, 0x04050000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5A4D
            )
        if msg_id == mav2.MAVLINK_MSG_ID_HOME_POSITION:
            return self._home()
        if msg_id == mav2.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION and self.gimbal:
            caps = (
                mav2.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS
                | mav2.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
                | mav2.GIMBAL_MANAGER_CAP_FLAGS_CAN_POINT_LOCATION_GLOBAL
            )
            return m.gimbal_manager_information_encode(
                boot_ms, caps, GIMBAL_DEVICE_ID, 0.0, 0.0, -math.pi / 2, 0.5, -math.pi, math.pi
            )
        if msg_id == mav2.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION and self.gimbal:
            return m.gimbal_device_information_encode(
                boot_ms,
                b"sitl",
                b"fake-gimbal",
                b"",
                1,
                1,
                0,
                0,
                0,
                0.0,
                0.0,
                -math.pi / 2,
                0.5,
                -math.pi,
                math.pi,
                GIMBAL_DEVICE_ID,
            )
        return None

    # mission protocol ------------------------------------------------------
    @staticmethod
    def _item(seq: int, it: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {"seq": seq}
        for k in MISSION_ITEM_KEYS:
            out[k] = it.get(k, 0)
        return out

    def _mission_ack(self, src: tuple[int, int], result: int, mission_type: int = 0) -> None:
        self._send(self._mav.mission_ack_encode(src[0], src[1], result, mission_type))

    def _on_mission_request_list(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        mt = getattr(msg, "mission_type", 0)
        if self.fail_mission_download and mt == 0:
            self._mission_ack(src, mav2.MAV_MISSION_DENIED, mt)
            return
        count = len(self._mission) if mt == 0 else 0
        self._send(self._mav.mission_count_encode(src[0], src[1], count, mt))

    def _on_mission_request_int(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        if getattr(msg, "mission_type", 0) != 0 or not 0 <= msg.seq < len(self._mission):
            self._mission_ack(src, mav2.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)
            return
        it = self._mission[msg.seq]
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
        if self.mission_item_delay_s > 0:
            self._later.append((now + self.mission_item_delay_s, answer))
        else:
            self._send(answer)

    _on_mission_request = _on_mission_request_int

    def _on_mission_count(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        mt = getattr(msg, "mission_type", 0)
        if mt != 0:
            self._mission_ack(src, mav2.MAV_MISSION_ACCEPTED, mt)
            return
        if msg.count == 0:
            self._mission = []
            self._uploads.append([])
            self._mission_ack(src, mav2.MAV_MISSION_ACCEPTED)
            return
        self._upload = _Upload(msg.count, last_rx=now)
        self._upload_src = src
        self._request_next(now)

    def _request_next(self, now: float) -> None:
        up = self._upload
        if up is None:
            return
        up.last_req = now
        src = self._upload_src
        self._send(self._mav.mission_request_int_encode(src[0], src[1], len(up.items), 0))

    def _upload_retry(self, now: float) -> None:
        up = self._upload
        if up is None:
            return
        if now - up.last_rx > 5.0:
            self._upload = None
        elif now - up.last_req > 0.3:
            self._request_next(now)

    def _on_mission_item_int(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        up = self._upload
        if up is None or getattr(msg, "mission_type", 0) != 0:
            return
        if msg.seq != len(up.items):
            self._request_next(now)
            return
        up.items.append(
            self._item(
                msg.seq,
                {k: getattr(msg, k) for k in MISSION_ITEM_KEYS},
            )
        )
        up.last_rx = now
        if len(up.items) == up.count:
            self._mission = up.items
            self._uploads.append(list(up.items))
            self._upload = None
            self._mission_ack(src, mav2.MAV_MISSION_ACCEPTED)
        else:
            self._request_next(now)

    def _on_mission_clear_all(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        if getattr(msg, "mission_type", 0) == 0:
            self._mission = []
        self._mission_ack(src, mav2.MAV_MISSION_ACCEPTED, getattr(msg, "mission_type", 0))

    # parameters, time ------------------------------------------------------
    def _param_value(self, name: str) -> Any:
        names = sorted(self._params)
        return self._mav.param_value_encode(
            name.encode(),
            self._params[name],
            mav2.MAV_PARAM_TYPE_REAL32,
            len(names),
            names.index(name),
        )

    def _on_param_request_list(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        for name in sorted(self._params):
            self._send(self._param_value(name))

    def _on_param_request_read(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        names = sorted(self._params)
        if msg.param_index >= 0 and msg.param_index < len(names):
            name = names[msg.param_index]
        if name in self._params:
            self._send(self._param_value(name))

    def _on_param_set(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if name:
            self._params[name] = float(msg.param_value)
            self._send(self._param_value(name))

    def _on_timesync(self, msg: Any, now: float, src: tuple[int, int]) -> None:
        if msg.tc1 == 0:
            self._send(self._mav.timesync_encode(time.monotonic_ns(), msg.ts1))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sitl.fake_autopilot",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--connect",
        default="udpout://127.0.0.1:14540",
        help="udpout://HOST:PORT (send to sard's udpin) or udpin://HOST:PORT",
    )
    parser.add_argument("--scenario", type=Path, help="scenario TOML (default: hover at 30 m)")
    parser.add_argument("--record", type=Path, help="write what was received as JSON at exit")
    parser.add_argument("--duration", type=float, default=0.0, help="stop after S s (0: never)")
    parser.add_argument("--drop", type=float, default=0.0, help="fraction of packets to drop")
    parser.add_argument("--system-id", type=int, default=1)
    args = parser.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario) if args.scenario else Scenario()
        fake = FakeAutopilot(args.connect, scenario=scenario, system_id=args.system_id)
    except ValueError as err:
        sys.stderr.write(f"fake_autopilot: error: {err}\n")
        return 2
    fake.drop_fraction = args.drop
    done = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda *_: done.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        fake.start()
        log.info("flying %s (%s) → %s:%d", scenario.name, scenario.autopilot, fake.host, fake.port)
        done.wait(args.duration if args.duration > 0 else None)
    finally:
        fake.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if args.record:
        args.record.write_text(json.dumps(fake.record(), indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(name)s: %(message)s")
    raise SystemExit(main())
