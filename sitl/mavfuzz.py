"""Mutated MAVLink frames for fuzzing sard's MAVLink input (MAVSDK behind `TelemetryHub`).

`Mutator(seed).frames()` yields datagrams built from valid MAVLink 2 frames of the messages sard
reads or answers (HEARTBEAT, GLOBAL_POSITION_INT, ATTITUDE_QUATERNION, GPS_RAW_INT, the gimbal
status, HOME_POSITION, COMMAND_ACK, the mission and parameter protocols, STATUSTEXT…), sent as
the autopilot (system 1, component 1) so that they get past MAVSDK's routing into its decoders.
Each datagram gets one mutation (`KINDS`): about half keep a *valid checksum* so that arbitrary
field values — NaN, ±inf, extreme integers, random bytes — reach the message handlers instead of
dying at the CRC check; the rest attack the framing (bit flips, truncation, bad length, garbage,
MAVLink 1, signed frames, several frames in one datagram).

`fuzz_udp(...)` sends them from the fake autopilot's socket at a bounded rate. Loopback only.
"""

from __future__ import annotations

import asyncio
import math
import random
import re
import struct
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterator
from typing import Any, Literal

from pymavlink.dialects.v20 import ardupilotmega as mav2

KINDS = (
    "bitflip",
    "random_payload_valid_crc",
    "special_floats_valid_crc",
    "extreme_ints_valid_crc",
    "bad_length_valid_crc",
    "truncate",
    "extend",
    "garbage",
    "mavlink1",
    "signed",
    "concat",
)
_SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 1e38, -1e38, 3.4e38, 0.0, -0.0, 1e-45)


def _templates(mav: Any) -> list[Any]:
    q = [1.0, 0.0, 0.0, 0.0]
    return [
        mav.heartbeat_encode(2, 3, 0x81, 4, 4, 3),
        mav.global_position_int_encode(1000, 502944000, 186733000, 275000, 15000, 1, 2, 3, 100),
        mav.attitude_quaternion_encode(1000, *q, 0.1, 0.1, 0.1, [0.0, 0.0, 0.0, 0.0]),
        mav.attitude_encode(1000, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),
        mav.gps_raw_int_encode(1000, 3, 502944000, 186733000, 275000, 100, 100, 0, 0, 12),
        mav.gimbal_device_attitude_status_encode(1, 154, 1000, 0, q, 0.0, 0.0, 0.0, 0, 0.0, 0.0),
        mav.home_position_encode(502944000, 186733000, 260000, 0, 0, 0, q, 0, 0, 0),
        mav.extended_sys_state_encode(0, 2),
        mav.sys_status_encode(0, 0, 0, 500, 12000, 100, 90, 0, 0, 0, 0, 0, 0),
        mav.command_ack_encode(511, 0, 0, 0, 1, 195),
        mav.mission_count_encode(1, 195, 3, 0),
        mav.mission_item_int_encode(1, 195, 0, 6, 16, 0, 1, 0, 0, 0, 0, 502944000, 186733000, 20),
        mav.mission_request_int_encode(1, 195, 0, 0),
        mav.mission_ack_encode(1, 195, 0, 0),
        mav.param_value_encode(b"SYSID_THISMAV", 1.0, 9, 100, 0),
        mav.statustext_encode(6, b"PreArm: fuzz", 0, 0),
        mav.autopilot_version_encode(0xFFFF, 1, 2, 3, 4, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, 0),
        mav.timesync_encode(0, 12345),
        mav.vfr_hud_encode(5.0, 5.0, 90, 50, 275.0, 0.0),
        mav.battery_status_encode(0, 0, 0, 2500, [4000] * 10, 1000, 1000, 1000, 80),
    ]


def _crc(header_and_payload: bytes, crc_extra: int) -> bytes:
    crc = mav2.x25crc(header_and_payload)
    crc.accumulate(bytes([crc_extra]))
    return struct.pack("<H", crc.crc)


class Mutator:
    """A seeded, endless stream of mutated MAVLink datagrams (see the module doc)."""

    def __init__(self, seed: int = 0, system: int = 1, component: int = 1) -> None:
        self.rng = random.Random(seed)
        self._mav = mav2.MAVLink(None, srcSystem=system, srcComponent=component)
        self._messages = _templates(self._mav)
        self._seq = 0
        self.kinds: Counter[str] = Counter()

    def valid_frame(self) -> tuple[bytes, Any]:
        msg = self.rng.choice(self._messages)
        self._mav.seq = self._seq = (self._seq + 1) % 256
        return msg.pack(self._mav), msg

    def _reframe(self, frame: bytes, payload: bytes, msg: Any, length: int | None = None) -> bytes:
        """The same header with a new payload and a valid CRC (MAVLink 2)."""
        header = bytearray(frame[:10])
        header[1] = len(payload) if length is None else length
        body = bytes(header) + payload
        return body + _crc(body[1:], msg.crc_extra)

    def _with_fields(self, frame: bytes, msg: Any, pick: Callable[[str], Any]) -> bytes:
        """Repack the message's payload with some fields replaced (valid CRC)."""
        fmt = type(msg).unpacker.format
        payload = bytearray(frame[10 : 10 + frame[1]])
        size = struct.calcsize(fmt)
        payload.extend(b"\0" * (size - len(payload)))
        values = list(struct.unpack(fmt, bytes(payload[:size])))
        codes = []
        for count, code in re.findall(r"(\d*)([a-zA-Z?])", fmt):
            codes += [code] * (1 if code == "s" else int(count or 1))
        for i, code in enumerate(codes):
            if i < len(values) and self.rng.random() < 0.5:
                new = pick(code)
                if new is not None:
                    values[i] = new
        packed = struct.pack(fmt, *values)
        while len(packed) > 1 and packed[-1] == 0:  # MAVLink 2 trims trailing zeros
            packed = packed[:-1]
        return self._reframe(frame, packed, msg)

    def _special(self, code: str) -> Any:
        if code in "fd":
            return self.rng.choice(_SPECIAL_FLOATS)
        return None

    def _extreme(self, code: str) -> Any:
        limits = {"b": (-128, 127), "B": (0, 255), "h": (-32768, 32767), "H": (0, 65535),
                  "i": (-(2**31), 2**31 - 1), "I": (0, 2**32 - 1),
                  "q": (-(2**63), 2**63 - 1), "Q": (0, 2**64 - 1)}  # fmt: skip
        if code in limits:
            lo, hi = limits[code]
            return self.rng.choice((lo, hi, 0, lo + 1, hi - 1))
        return None

    def mutate(self, kind: str) -> bytes:
        r = self.rng
        frame, msg = self.valid_frame()
        if kind == "bitflip":
            b = bytearray(frame)
            for _ in range(r.randint(1, 8)):
                b[r.randrange(len(b))] ^= 1 << r.randrange(8)
            return bytes(b)
        if kind == "random_payload_valid_crc":
            n = r.randint(1, 255)
            return self._reframe(frame, r.randbytes(n), msg)
        if kind == "special_floats_valid_crc":
            return self._with_fields(frame, msg, self._special)
        if kind == "extreme_ints_valid_crc":
            return self._with_fields(frame, msg, self._extreme)
        if kind == "bad_length_valid_crc":
            payload = frame[10 : 10 + frame[1]]
            return self._reframe(frame, payload, msg, length=r.randint(0, 255))
        if kind == "truncate":
            return frame[: r.randrange(1, len(frame))]
        if kind == "extend":
            return frame + r.randbytes(r.randint(1, 64))
        if kind == "garbage":
            head = bytes([0xFD]) if r.random() < 0.5 else b""
            return head + r.randbytes(r.randint(0, 300))
        if kind == "mavlink1":
            b = bytearray([0xFE, r.randint(0, 255), r.randint(0, 255), 1, 1, r.randint(0, 255)])
            return bytes(b) + r.randbytes(r.randint(0, 260))
        if kind == "signed":
            b = bytearray(frame)
            b[2] |= 0x01  # incompat flag: signed
            return bytes(b) + r.randbytes(13)
        if kind == "concat":
            parts = [self.mutate(r.choice(KINDS[:-1])) for _ in range(r.randint(2, 5))]
            return b"".join(parts)
        raise ValueError(kind)

    def frames(self) -> Iterator[bytes]:
        while True:
            kind = self.rng.choice(KINDS)
            self.kinds[kind] += 1
            yield self.mutate(kind)


async def fuzz_udp(
    send: Callable[[bytes], bool], count: int, *, seed: int = 0, rate_hz: float = 5000.0
) -> Mutator:
    """Send ``count`` mutated datagrams through ``send`` (False: the socket is full, retry
    later) at about ``rate_hz``; the mutator (with its per-kind counts) is returned.

    ``send`` is the fake autopilot's own socket (`FakeAutopilot.send_raw`): sard's link accepts
    datagrams only from its peer (`sard.telemetry.udplink`), and a corrupt radio link garbles
    what comes from the autopilot's address. Loopback only, as the fake is."""
    mutator = Mutator(seed)
    batch = max(1, int(rate_hz / 100))
    t0 = time.monotonic()
    frames = mutator.frames()
    for sent in range(0, count, batch):
        for _ in range(min(batch, count - sent)):
            if not send(next(frames)):
                await asyncio.sleep(0.001)
        ahead = (sent + batch) / rate_hz - (time.monotonic() - t0)
        await asyncio.sleep(max(0.0, ahead))
    return mutator


async def fuzz_hub(
    count: int,
    *,
    seed: int = 0,
    rate_hz: float = 5000.0,
    stall_s: float = 3.0,
    wire: Literal["udp", "tcp", "serial"] = "udp",
) -> dict[str, Any]:
    """The fake autopilot streams to a real `TelemetryHub` while ``count`` mutated datagrams
    hit the same port (``wire``: UDP; TCP; a serial line, the fake's pseudo-terminal, where a
    write the pty cannot take whole tears a frame as line noise would). Returns the figures:
    frames, per-kind counts, unhandled exceptions (loop handler + a dead hub task), the longest
    time without a pose, samples rejected, whether the link was healthy again within
    ``stall_s`` and a STATUSTEXT still went out."""
    from sard.config.link import MavlinkConfig, TelemetryConfig
    from sard.mavlink import MavlinkOut
    from sard.telemetry import PoseUnavailable, TelemetryHub
    from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
    from sitl.scenario import Flight, Scenario

    loop = asyncio.get_running_loop()
    unhandled: list[str] = []
    previous = loop.get_exception_handler()
    loop.set_exception_handler(lambda _loop, ctx: unhandled.append(str(ctx.get("message"))))
    port = free_udp_port()
    tmp = tempfile.TemporaryDirectory(prefix="sard-fuzz-")
    fake_url, hub_url = {
        "udp": (f"udpout://127.0.0.1:{port}", f"udpin://127.0.0.1:{port}"),
        "tcp": ("tcpin://127.0.0.1:0", "tcpout://127.0.0.1:{port}"),
        "serial": (f"pty://{tmp.name}/tty", f"serial://{tmp.name}/tty:921600"),
    }[wire]
    survey = Scenario(name="fuzz", arm_at_s=0.0, flight=Flight(pattern="lawnmower"))
    figures: dict[str, Any] = {"frames": count, "seed": seed, "wire": wire}
    try:
        with tmp, FakeAutopilot(fake_url, scenario=survey, seed=seed) as fake:
            url = hub_url.format(port=fake.port)
            cfg = TelemetryConfig(connect=url, connect_timeout_s=5.0)
            async with TelemetryHub(cfg) as hub:
                await hub.wait_connected(timeout_s=10.0)
                await wait_for(lambda: hub.state().healthy, 10.0, "a healthy link")
                longest = 0.0
                last_pose = time.monotonic()
                done = asyncio.Event()

                async def watch() -> None:
                    nonlocal longest, last_pose
                    while not done.is_set():
                        now = time.monotonic()
                        try:
                            hub.pose_at(now)
                            last_pose = now
                        except PoseUnavailable:
                            longest = max(longest, now - last_pose)
                        await asyncio.sleep(0.05)

                watcher = asyncio.create_task(watch(), name="pose watcher")
                t0 = time.monotonic()
                try:
                    mutator = await fuzz_udp(fake.send_raw, count, seed=seed, rate_hz=rate_hz)
                finally:
                    figures["seconds"] = time.monotonic() - t0
                    done.set()
                    await watcher
                figures["kinds"] = dict(mutator.kinds)
                figures["longest_without_pose_s"] = round(longest, 3)
                figures["rejected"] = {n: s.rejected for n, s in hub.state().streams.items()}
                link = hub.state().socket
                figures["junk_bytes"] = None if link is None else link.junk
                try:
                    figures["healthy_after_s"] = await wait_for(
                        lambda: hub.state().healthy, stall_s, "healthy"
                    )
                except TimeoutError:
                    figures["healthy_after_s"] = None
                sent = await MavlinkOut(hub, MavlinkConfig()).send_text("after the fuzz")
                figures["statustext_after"] = sent and await _heard(fake, "after the fuzz")
                figures["hub_running"] = hub.running
            figures["autopilot_received"] = fake.received
    finally:
        loop.set_exception_handler(previous)
    figures["unhandled"] = unhandled + ([] if figures.get("hub_running") else ["hub task ended"])
    return figures


async def _heard(fake: Any, text: str) -> bool:
    for _ in range(100):
        if any(s.text == text for s in fake.statustexts):
            return True
        await asyncio.sleep(0.02)
    return False
