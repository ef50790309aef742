"""sard's own TCP and serial links (`sard.telemetry.streamlink`): frames cut from a byte stream
however it was split, then real MAVLink to the fake autopilot over TCP on 127.0.0.1 and over a
pseudo-terminal (a serial line as the kernel gives it: termios, EIO when the far end goes)."""

from __future__ import annotations

import asyncio
import random
import socket
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from link_support import connected_hub
from prometheus_client import generate_latest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from sard.config.link import TelemetryConfig
from sard.health.metrics import Metrics
from sard.service.health import link_health
from sard.telemetry import TelemetryHub
from sard.telemetry.identity import Identity
from sard.telemetry.seqloss import MAX_FRAME
from sard.telemetry.streamlink import FrameReader
from sitl.autopilot import FakeAutopilot, wait_for
from sitl.scenario import Flight, Scenario

ORBIT = Scenario(name="orbit", arm_at_s=0.0, flight=Flight(pattern="orbit", altitude_m=30.0))


# --------------------------------------------------------------------------- the frames
def _frames(seqs: list[int]) -> list[bytes]:
    mav = mav2.MAVLink(None, srcSystem=3, srcComponent=1)
    out = []
    for i, seq in enumerate(seqs):
        mav.seq = seq
        msg = (
            mav2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
            if i % 2
            else mav2.MAVLink_statustext_message(4, b"SAR %d" % i, 0, 0)
        )
        out.append(bytes(msg.pack(mav)))
    return out


@settings(max_examples=200, deadline=None)
@given(
    seqs=st.lists(st.integers(0, 255), min_size=1, max_size=12),
    junk=st.lists(st.binary(max_size=40), min_size=13, max_size=13),
    cuts=st.lists(st.integers(1, 64), min_size=1, max_size=50),
)
def test_any_split_of_frames_and_junk_gives_the_frames_and_counts_the_junk(
    seqs: list[int], junk: list[bytes], cuts: list[int]
) -> None:
    """Junk between frames (a noisy UART, a torn TCP write) may hold magic bytes that start a
    "frame" and fail its CRC; the frames after it are still found, the junk is counted, and
    nothing else is ever held back longer than one frame's bytes."""
    frames = _frames(seqs)
    pad = bytes(MAX_FRAME + 20)  # a false magic in the last junk waits for at most this much
    stream = b"".join(j + f for j, f in zip(junk, frames, strict=False)) + junk[-1] + pad
    reader, got, heard = FrameReader(), bytearray(), []
    i, k = 0, 0
    while i < len(stream):
        n = cuts[k % len(cuts)]
        got += reader.feed(stream[i : i + n], lambda s, c, q: heard.append((s, c, q)))
        i, k = i + n, k + 1
        assert len(reader._buf) <= MAX_FRAME
    assert bytes(got) == b"".join(frames)
    assert heard == [(3, 1, q) for q in seqs]
    assert reader.junk == len(stream) - sum(map(len, frames))


def test_a_partial_frame_from_a_lost_connection_is_junk_not_glued_to_the_next() -> None:
    one, two = _frames([1, 2])
    reader = FrameReader()
    assert reader.feed(one[:7]) == b""
    reader.reset()  # the TCP connection / the serial device went away here
    assert reader.feed(two) == two
    assert reader.junk == 7


# --------------------------------------------------------------------------- TCP
@pytest.mark.e2e
async def test_tcp_link_counts_loss_and_comes_back_after_the_autopilot_restarts() -> None:
    """SITL's TCP port: sard connects out, measures loss from the sequence numbers as on UDP
    (MAVSDK's own TCP connection had no counter), and after the autopilot drops the connection
    and restarts, connects again by itself: same MAVSDK, same identity."""
    with FakeAutopilot("tcpin://127.0.0.1:0", scenario=ORBIT, system_id=5) as fake:
        url = f"tcpout://127.0.0.1:{fake.port}"
        async with connected_hub(fake, connect=url) as hub:
            assert hub.identity == Identity(5, 191)
            fake.drop_fraction = 0.2
            await wait_for(lambda: fake.dropped >= 60, 10.0, "60 messages lost in the air")
            fake.drop_fraction = 0.0
            await asyncio.sleep(0.3)
            loss = hub.state().loss
            assert loss is not None
            assert abs(loss.lost - fake.dropped) <= 0.1 * fake.dropped + 2, (loss, fake.dropped)
            fake.reboot(downtime_s=1.0)  # shorter than MAVSDK's 3 s heartbeat timeout
            await wait_for(lambda: (hub.state().socket or _Never).peer_changes == 1, 8.0, "again")
            seen = hub.state().streams["position"].count
            await wait_for(lambda: hub.state().streams["position"].count > seen + 5, 8.0, "data")
            sock = hub.state().socket
            assert sock is not None
            assert (sock.peer, sock.peer_changes, sock.error) == (f"127.0.0.1:{fake.port}", 1, None)
            assert hub.identity == Identity(5, 191)
            assert fake.received > 0


@pytest.mark.e2e
async def test_a_peer_that_drops_every_connection_at_once_is_retried_with_backoff() -> None:
    """A router that accepts and closes at once (or a flapping USB port): sard connects again
    after 0.5, 1, 2… s, not in a tight loop (which made hundreds of connections a second)."""
    accepted = 0

    async def drop(_r: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        nonlocal accepted
        accepted += 1
        writer.close()

    server = await asyncio.start_server(drop, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    cfg = TelemetryConfig(connect=f"tcpout://127.0.0.1:{port}", connect_timeout_s=5.0)
    try:
        async with TelemetryHub(cfg, mount="gimbal") as hub:
            await asyncio.sleep(3.2)
            assert hub.running and not hub.connected
    finally:
        server.close()
        await server.wait_closed()
    await asyncio.get_running_loop().shutdown_default_executor()
    assert 2 <= accepted <= 5, accepted  # at 0, 0.5, 1.5, 3.5 s: four at most in 3.2 s


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.e2e
async def test_tcpin_takes_one_peer_and_refuses_a_second_client() -> None:
    """As ``udpin``'s single peer: while the autopilot's connection is up, a second client (a
    spoofer, a misconfigured router) is closed at once, counted and named in health."""
    port = _free_tcp_port()
    with FakeAutopilot(f"tcpout://127.0.0.1:{port}", scenario=ORBIT) as fake:
        async with connected_hub(fake, connect=f"tcpin://127.0.0.1:{port}") as hub:
            await wait_for(lambda: hub.state().fresh, 5.0, "fresh pose streams")
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            writer.write(_frames([9])[0])
            assert await asyncio.wait_for(reader.read(100), 5.0) == b""  # closed by sard
            writer.close()
            sock = hub.state().socket
            assert sock is not None and sock.foreign == 1
            assert sock.peer == f"127.0.0.1:{fake.source_port}"
            check = link_health(hub.state(), 2.0)
            assert check.level == "degraded"
            assert "refusing connections from a second source" in check.reason
            assert hub.connected and fake.received > 0


# --------------------------------------------------------------------------- serial
@pytest.mark.e2e
async def test_serial_link_waits_for_its_device_and_reopens_it_after_an_unplug(
    tmp_path: Path,
) -> None:
    """A USB autopilot: the device is not there when sard starts (health says why), appears,
    is unplugged (the read fails with EIO) and comes back as a new tty behind the same udev
    link. sard opens it each time by itself."""
    device = tmp_path / "ttyFC"
    cfg = TelemetryConfig(connect=f"serial://{device}:921600", connect_timeout_s=5.0)
    async with TelemetryHub(cfg, mount="gimbal") as hub:
        await wait_for(lambda: hub.state().socket is not None, 5.0, "the link made")
        await wait_for(lambda: (hub.state().socket or _Never).error is not None, 5.0, "an error")
        check = link_health(hub.state(), 2.0)
        assert check.level == "failed"
        assert f"cannot open {device}: No such file or directory" in check.reason
        with FakeAutopilot(f"pty://{device}", scenario=ORBIT, system_id=4) as fake:
            await hub.wait_connected(timeout_s=10.0)
            assert hub.identity == Identity(4, 191)
            await wait_for(lambda: hub.state().fresh, 5.0, "fresh pose streams")
            fake.reboot(downtime_s=0.5)
            await wait_for(lambda: (hub.state().socket or _Never).peer_changes == 1, 10.0, "reopen")
            await wait_for(lambda: hub.connected and hub.state().fresh, 10.0, "fresh again")
            assert fake.received > 0
            sock = hub.state().socket
            assert sock is not None and sock.peer == str(device) and sock.error is None
    await asyncio.get_running_loop().shutdown_default_executor()


@pytest.mark.e2e
async def test_a_device_that_is_not_a_serial_line_is_said_so_and_retried(tmp_path: Path) -> None:
    """A config pointing at a regular file (a typo'd path, a log): health says so, the hub
    keeps running and trying (it may be a udev link not made yet), nothing raises."""
    device = tmp_path / "ttyFC"
    device.write_bytes(b"not a tty")
    cfg = TelemetryConfig(connect=f"serial://{device}:57600", connect_timeout_s=5.0)
    async with TelemetryHub(cfg, mount="gimbal") as hub:
        await wait_for(lambda: (hub.state().socket or _Never).error is not None, 5.0, "an error")
        assert (hub.state().socket or _Never).error == f"cannot open {device}: not a serial device"
        await asyncio.sleep(0.7)  # past the first retry
        assert hub.running and not hub.connected
    await asyncio.get_running_loop().shutdown_default_executor()


class _Never:
    """What a link without counters reads as in the waits above."""

    error = None
    peer_changes = -1
    junk = -1


@pytest.mark.e2e
async def test_junk_on_the_line_never_reaches_mavsdk_and_the_link_stays_up(
    tmp_path: Path,
) -> None:
    """Line noise on a serial link: counted as junk, the frames around it still arrive."""
    device = tmp_path / "ttyFC"
    with FakeAutopilot(f"pty://{device}", scenario=ORBIT) as fake:
        async with connected_hub(fake, connect=f"serial://{device}:57600") as hub:
            rng = random.Random(4)
            for _ in range(20):
                assert fake.send_raw(bytes(rng.randrange(256) for _ in range(50)))
                await asyncio.sleep(0.02)
            await wait_for(lambda: (hub.state().socket or _Never).junk >= 900, 5.0, "junk")
            metrics = Metrics()
            metrics.watch_link(hub.state)
            text = generate_latest(metrics.registry).decode()  # not the process's: it reads /proc
            [junk] = [ln for ln in text.splitlines() if ln.startswith("sard_link_junk_bytes_total")]
            assert float(junk.split()[-1]) >= 900
            assert "sard_link_unsent_bytes_total 0.0" in text
            before = hub.state().streams["position"].count
            await wait_for(
                lambda: hub.state().streams["position"].count > before + 5, 5.0, "positions"
            )
            assert hub.connected and hub.state().fresh
