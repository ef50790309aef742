"""Cursor-on-Target against real peers on loopback: a TCP CoT server reading with pytak's own
receive side (a TAK server's CoT port), ATAK's SA multicast group joined on 127.0.0.1 (TTL 0:
nothing leaves the machine), and the whole daemon with `[tak]` on against the fake autopilot."""

from __future__ import annotations

import asyncio
import math
import re
import socket
import ssl
from pathlib import Path

import aiohttp
import cv2
import pytest
from cot_support import DRONE
from cot_support import person as _person
from tls_support import Pki, make_pki

from sard.config import parse_config
from sard.config.tak import TakConfig
from sard.health import Metrics
from sard.integrations.cot import CE90_PER_SIGMA
from sard.integrations.tak import CotSender
from sard.service.wiring import build_service
from sard.track import GroundPoint, ground_distance_m
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.demo import scenario_path
from sitl.scenario import Flight, Scenario
from sitl.scene import SceneRenderer, load_scene
from sitl.tak import CotListener, CotServer

pytestmark = pytest.mark.integrations

HOVER = Scenario(name="hover", arm_at_s=0.0, flight=Flight(pattern="hover", altitude_m=15.0))


def _sender(url: str, **tak: object) -> tuple[CotSender, Metrics]:
    metrics = Metrics()
    cfg = TakConfig.model_validate({"enabled": True, "url": url, "drone_interval_s": 0.2,
                                    "retry_interval_s": 0.1, **tak})  # fmt: skip
    return CotSender(cfg, metrics, drone=lambda: DRONE), metrics


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


async def test_a_tak_server_gets_the_person_and_drone_and_every_marker_again_after_a_restart() -> (
    None
):
    async with CotServer() as server:
        sender, metrics = _sender(server.url)
        task = asyncio.create_task(sender.run())
        try:
            sender.offer_person(_person(3))
            await wait_for(lambda: server.of("sard.person.") and server.of("sard.uav"), 10,
                           "the person and the drone at the server")  # fmt: skip
            person = server.of("sard.person.")[0]
            assert person.uid == f"sard.person.{sender.run_id}.3"
            assert person.ce == pytest.approx(round(CE90_PER_SIGMA * 4.0, 1))
            assert sender.checks()[0].level == "ok"
            # the server goes away: degraded, with the reason; the person's update is kept
            await server.stop()
            await wait_for(lambda: sender.checks()[0].level == "degraded", 10, "degraded")
            assert "unreachable" in sender.checks()[0].reason
            before = len(server.events)
            sender.offer_person(_person(4))
            await server.start()  # the same port: back, and the markers are sent again
            await wait_for(lambda: {"3", "4"} <= {e.uid.rsplit(".", 1)[1]
                                                  for e in server.events[before:]
                                                  if e.uid.startswith("sard.person.")},
                           15, "both persons after the restart")  # fmt: skip
            await wait_for(lambda: sender.checks()[0].level == "ok", 5, "ok again")
            assert server.connections >= 2
            assert metrics.value("sard_cot_events_total", kind="person") >= 3
            assert metrics.value("sard_cot_events_total", kind="drone") >= 1
        finally:
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task


async def test_an_unreachable_server_is_degraded_with_the_reason() -> None:
    sender, _ = _sender(f"tcp://127.0.0.1:{_free_tcp_port()}")
    task = asyncio.create_task(sender.run())
    try:
        await wait_for(lambda: sender.checks()[0].level == "degraded", 10, "degraded")
        assert "refused" in sender.checks()[0].reason.lower()
    finally:
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task


@pytest.mark.parametrize("group", ["239.2.3.1", None], ids=["sa-multicast", "unicast"])
async def test_udp_to_the_sa_group_on_loopback_or_a_unicast_peer(group: str | None) -> None:
    port = free_udp_port()
    host = group or "127.0.0.1"
    async with CotListener(port, group) as listener:
        sender, _ = _sender(f"udp+wo://{host}:{port}", multicast_interface="127.0.0.1",
                            multicast_ttl=0)  # fmt: skip
        task = asyncio.create_task(sender.run())
        try:
            sender.offer_person(_person(9))
            await wait_for(lambda: {e.uid for e in listener.events} >= {
                f"sard.person.{sender.run_id}.9", "sard.uav"}, 10, "both over UDP")  # fmt: skip
            assert sender.checks()[0].level == "ok"
        finally:
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task


@pytest.mark.e2e
async def test_the_daemon_puts_the_person_and_itself_on_the_tak_server(
    model: str, tmp_path: Path
) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    scene = SceneRenderer(load_scene(scenario_path("demo")), width=640, height=360)
    assert cv2.imwrite(str(frames / "0.png"), scene.render(10.0).image)  # one person, 0.7
    link = free_udp_port()
    async with CotServer() as server:
        cfg = parse_config(
            {
                "service": {"state_dir": str(tmp_path / "state")},
                "camera": {"source": str(frames), "fps": 5.0, "loop": True, "width": 640,
                           "height": 360},
                "detect": {"model": model, "tiling": "off", "input_size": 640},
                "telemetry": {"connect": f"udpin://127.0.0.1:{link}"},
                "alerts": {"geocode": False},
                "health": {"port": 0},
                "tak": {"enabled": True, "url": server.url, "callsign": "sard-7",
                        "drone_interval_s": 0.5},
            }
        )  # fmt: skip
        with FakeAutopilot(f"udpout://127.0.0.1:{link}", scenario=HOVER) as fake:
            service = build_service(cfg)
            task = asyncio.create_task(service.run(), name="daemon under test")
            try:
                await wait_for(lambda: server.of("sard-7.person.") and server.of("sard-7.uav"),
                               40, "the person and the drone at the TAK server")  # fmt: skip
                truth = fake.true_pose()
                async with (
                    aiohttp.ClientSession() as http,
                    http.get(f"http://127.0.0.1:{service.health_port}/healthz") as resp,
                ):
                    health = await resp.json()
                assert service.processor is not None
                tracks = dict(service.processor.confirmed)
            finally:
                service.stop()
                await asyncio.wait_for(task, timeout=10)
    tak = next(c for c in health["checks"] if c["name"] == "tak")
    assert tak["level"] == "ok", tak
    person = server.of("sard-7.person.")[-1]
    track_id = int(person.uid.rsplit(".", 1)[1])
    fix = tracks[track_id].position
    assert fix is not None
    here = GroundPoint(person.lat, person.lon, fix.cov_ne, fix.sigma_m)
    assert ground_distance_m(here, fix) <= fix.sigma_m + 1e-3  # the fused fix, as it moved
    sigma = float(re.search(r"sigma_m (\d+\.\d)", person.remarks or "")[1])  # type: ignore[index]
    assert person.ce == pytest.approx(round(CE90_PER_SIGMA * sigma, 1), abs=0.11)
    assert (person.type, person.how) == ("b-m-p-s-m", "m-g")
    assert "model " in (person.remarks or "") and "drone sard-7" in (person.remarks or "")
    drone = server.of("sard-7.uav")[-1]
    assert drone.callsign == "sard-7" and drone.type == "a-f-A-M-F-Q"
    far = ground_distance_m(GroundPoint(drone.lat, drone.lon, fix.cov_ne, 0.0),
                            GroundPoint(truth.lat_deg, truth.lon_deg, fix.cov_ne, 0.0))  # fmt: skip
    assert far < 5.0, far  # a hover: where the fake autopilot is
    assert drone.course is not None and math.isfinite(drone.course)
    assert service.metrics.value("sard_cot_events_total", kind="person") >= 1
    await asyncio.get_running_loop().shutdown_default_executor()


def _server_tls(pki: Pki) -> ssl.SSLContext:
    """A TAK server's 8089: its certificate, and a client certificate from its CA required."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.load_cert_chain(pki.server_cert, pki.server_key)
    ctx.load_verify_locations(pki.ca)
    ctx.verify_mode = ssl.CERT_REQUIRED
    return ctx


async def test_tls_to_a_tak_server_with_a_client_certificate(tmp_path: Path) -> None:
    pki = await asyncio.to_thread(make_pki, tmp_path)
    ctx = await asyncio.to_thread(_server_tls, pki)
    async with CotServer(ssl=ctx) as server:
        sender, _ = _sender(server.url, tls_ca_file=str(pki.ca),
                            tls_client_cert=str(pki.client_cert),
                            tls_client_key=str(pki.client_key))  # fmt: skip
        task = asyncio.create_task(sender.run())
        try:
            sender.offer_person(_person(5))
            await wait_for(lambda: server.of("sard.person.") and server.of("sard.uav"), 10,
                           "the person and the drone over TLS")  # fmt: skip
            assert sender.checks()[0].level == "ok"
        finally:
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task


async def test_tls_with_a_certificate_the_server_does_not_trust_is_degraded(
    tmp_path: Path,
) -> None:
    pki = await asyncio.to_thread(make_pki, tmp_path)
    (tmp_path / "other").mkdir()
    stranger = await asyncio.to_thread(make_pki, tmp_path / "other")  # another CA's client
    ctx = await asyncio.to_thread(_server_tls, pki)
    async with CotServer(ssl=ctx) as server:
        sender, _ = _sender(server.url, tls_ca_file=str(pki.ca),
                            tls_client_cert=str(stranger.client_cert),
                            tls_client_key=str(stranger.client_key))  # fmt: skip
        task = asyncio.create_task(sender.run())
        try:
            await wait_for(lambda: sender.checks()[0].level == "degraded", 10, "degraded")
            assert not server.events
        finally:
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task
