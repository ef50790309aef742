"""The autopilot link through a lossy UDP relay (`sitl.udp_proxy`): black-holed both ways.

tests/test_link_faults.py already covers the fake autopilot's own fault hooks (black-hole of
its sends, reboot from a new source port, heartbeat loss, 20 % loss, corrupt values); here the
radio is a separate relay that also loses what sard sends, and the pose error against the truth
is measured. `benchmarks/packet_loss.py` runs 5 % and 20 % loss for minutes through it.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import time
from collections.abc import Callable

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav2

from sard.config.link import TelemetryConfig
from sard.telemetry import PoseUnavailable, TelemetryHub
from sard.track import GroundPoint, ground_distance_m
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.scenario import Flight, Scenario
from sitl.udp_proxy import UdpProxy

pytestmark = [pytest.mark.fault, pytest.mark.e2e]
SURVEY = Scenario(name="survey", arm_at_s=0.0, flight=Flight(pattern="lawnmower"))


def _pose(hub: TelemetryHub) -> bool:
    hub.pose_at(time.monotonic())
    return True


async def test_blackholed_relay_is_stale_then_resumes(
    record_property: Callable[[str, object], None],
) -> None:
    port = free_udp_port()
    with (
        UdpProxy(port) as proxy,
        FakeAutopilot(
            f"udpout://127.0.0.1:{proxy.port}", scenario=SURVEY, seed=3, profile="ardupilot"
        ) as fake,
    ):
        cfg = TelemetryConfig(connect=f"udpin://127.0.0.1:{port}", connect_timeout_s=5.0)
        async with TelemetryHub(cfg) as hub:
            await hub.wait_connected(timeout_s=10.0)
            await wait_for(lambda: hub.state().healthy, 10.0, "a healthy link")
            proxy.blackhole(5.0)
            t0 = time.monotonic()
            stale_s = await wait_for(lambda: not hub.state().fresh, 3.5, "stale reported")
            with pytest.raises(PoseUnavailable):  # no fix can be made from a stale pose
                hub.pose_at(time.monotonic())
            await wait_for(lambda: not hub.state().connected, 3.5, "link down")
            down_s = time.monotonic() - t0
            await asyncio.sleep(max(0.0, 5.0 - (time.monotonic() - t0)))
            resumed_s = await wait_for(lambda: hub.state().healthy, 2.0, "resumed")
            await wait_for(lambda: _pose(hub), 1.0, "a pose", retry_on=(PoseUnavailable,))
            # the pose a moment ago needs a GPS report from before that moment and after the
            # black hole; GPS_RAW_INT (1 Hz or so) can be the last stream back, so wait for one
            await wait_for(lambda: hub.pose_at(time.monotonic() - 0.15), 3.0,
                           "the pose a moment ago", retry_on=(PoseUnavailable,))  # fmt: skip
            now = time.monotonic() - 0.15
            got, truth = hub.pose_at(now), fake.true_pose(now)
            zero = np.zeros((2, 2))
            err_m = ground_distance_m(
                GroundPoint(got.lat_deg, got.lon_deg, zero, 0.0),
                GroundPoint(truth.lat_deg, truth.lon_deg, zero, 0.0),
            )
        dropped = proxy.stats.up.dropped + proxy.stats.down.dropped
    await asyncio.get_running_loop().shutdown_default_executor()
    figures = (
        f"stale after {stale_s:.2f} s, down after {down_s:.2f} s, healthy {resumed_s:.2f} s "
        f"after restore, pose error {err_m:.2f} m, {dropped} datagrams dropped"
    )
    for key, value in (("stale_s", stale_s), ("down_s", down_s), ("resumed_s", resumed_s),
                       ("pose_error_m", err_m)):  # fmt: skip
        record_property(key, value)
    assert proxy.stats.down.dropped > 0, figures  # what sard sent was lost too
    assert stale_s <= 3.5 and resumed_s <= 2.0, figures
    assert err_m < 2.0, figures


def _udp_ports_held() -> set[int]:
    """Local ports of every UDP socket this process holds (via /proc: fd inodes → net/udp*)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        with contextlib.suppress(OSError):
            target = os.readlink(f"/proc/self/fd/{fd}")
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    ports = set()
    for table in ("/proc/self/net/udp", "/proc/self/net/udp6"):
        with contextlib.suppress(OSError), open(table, encoding="ascii") as fh:
            for row in fh.readlines()[1:]:
                cols = row.split()
                if cols[9] in inodes:
                    ports.add(int(cols[1].rsplit(":", 1)[1], 16))
    return ports


async def test_no_port_sard_holds_bridges_a_stranger_to_the_autopilot() -> None:
    """Issue 17 item 1: the loss counter's forwarding side socket (0.0.0.0:<ephemeral>) passed
    a stranger's force-disarm to the autopilot and a spoofed position into sard's pose. Now a
    stranger's datagrams to every UDP port sard holds reach neither, and are counted."""
    before = _udp_ports_held()
    link = free_udp_port()
    hover = Scenario(name="hover", arm_at_s=0.0, flight=Flight(pattern="hover", altitude_m=15.0))
    cfg = TelemetryConfig(connect=f"udpin://127.0.0.1:{link}", connect_timeout_s=5.0)
    gcs = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    ap = mav2.MAVLink(None, srcSystem=1, srcComponent=1)  # the autopilot's own ids, spoofed
    with FakeAutopilot(f"udpout://127.0.0.1:{link}", scenario=hover, profile="ardupilot") as fake:
        async with TelemetryHub(cfg) as hub:
            await hub.wait_connected(timeout_s=8.0)
            await wait_for(lambda: _pose(hub), 8.0, "a pose", retry_on=(PoseUnavailable,))
            ports = _udp_ports_held() - before - {fake.source_port}
            assert link in ports
            truth = hub.latest_position()
            assert truth is not None
            stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                for k in range(20):
                    disarm = gcs.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
                    text = gcs.statustext_encode(2, b"INJECTED")
                    spoof = ap.global_position_int_encode(
                        k, int((truth.lat_deg + 0.01) * 1e7), int(truth.lon_deg * 1e7),
                        300_000, 15_000, 0, 0, 0, 0,
                    )  # fmt: skip
                    for port in ports:
                        for msg in (disarm, text, spoof):
                            stranger.sendto(bytes(msg.pack(gcs if msg is not spoof else ap)),
                                            ("127.0.0.1", port))  # fmt: skip
                    await asyncio.sleep(0.05)
                await asyncio.sleep(0.5)
            finally:
                stranger.close()
            assert not [c for c in fake.commands if c.command == 400], fake.commands
            assert not [s for s in fake.statustexts if "INJECTED" in s.text]
            now = hub.latest_position()
            assert now is not None and abs(now.lat_deg - truth.lat_deg) < 1e-4  # < 11 m, not 1 km
            state = hub.state()
            assert state.socket is not None and state.socket.foreign >= 20 * len(ports)
            assert state.connected and state.fresh
