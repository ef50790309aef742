"""sard's MQTT channel end to end on a real Mosquitto: a live service's status, person JSON
(the webhook's schema, image null) and snapshot JPEG; then a fleet of three live services
against three fake autopilots (system ids 1, 2, 3), merged by `sard fleet`'s subscriber: the
person two drones see is one person with both sightings.

The three services run concurrently in this process at 640×360 and 2 fps (a 2-core machine:
three full-size detectors would not keep up)."""

from __future__ import annotations

import asyncio
import itertools
import json
from collections.abc import AsyncIterator, Iterator
from contextlib import AsyncExitStack, asynccontextmanager
from datetime import datetime
from pathlib import Path
from typing import Any

import aiohttp
import cv2
import jsonschema
import numpy as np
import pytest
from mqtt_support import Collector, Mosquitto, running_broker

from sard.alerts.payload import SCHEMA_PATH
from sard.config import parse_config
from sard.config.mqtt import MqttConfig
from sard.fleet.service import serving, subscribe
from sard.fleet.state import FleetState
from sard.service.daemon import Service
from sard.service.wiring import build_service
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.demo import scenario_path
from sitl.scenario import Flight, Origin, Scenario
from sitl.scene import SceneRenderer, load_scene

pytestmark = [pytest.mark.integrations, pytest.mark.e2e, pytest.mark.slow]

HOVER = Flight(pattern="hover", altitude_m=15.0)


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Mosquitto]:
    yield from running_broker(tmp_path / "broker")


@pytest.fixture
def frames(tmp_path: Path) -> Path:
    folder = tmp_path / "frames"
    folder.mkdir()
    scene = SceneRenderer(load_scene(scenario_path("demo")), width=640, height=360)
    assert cv2.imwrite(str(folder / "0.png"), scene.render(10.0).image)  # one person
    return folder


def _config(workdir: Path, frames: Path, model: str, link: int, mqtt_port: int) -> Any:
    return parse_config(
        {
            "service": {"state_dir": str(workdir / "state")},
            "camera": {"source": str(frames), "fps": 2.0, "loop": True, "width": 640,
                       "height": 360},
            "detect": {"model": model, "tiling": "off", "input_size": 640},
            "telemetry": {"connect": f"udpin://127.0.0.1:{link}"},
            "alerts": {"geocode": False, "require_in_air": False, "min_height_m": 0.0,
                       "exclusion_radius_m": 0.0},
            "health": {"port": 0},
            "mqtt": {"enabled": True, "port": mqtt_port, "retry_max_s": 1.0,
                     "person_interval_s": 1.0, "snapshot_interval_s": 5.0},
        }
    )  # fmt: skip


@asynccontextmanager
async def live(
    workdir: Path, frames: Path, model: str, broker: Mosquitto, *, system_id: int, origin: Origin
) -> AsyncIterator[Service]:
    """One sard service (mqtt on) against its own fake autopilot."""
    link = free_udp_port()
    cfg = _config(workdir, frames, model, link, broker.port)
    scenario = Scenario(name="hover", arm_at_s=0.0, origin=origin, flight=HOVER)
    with FakeAutopilot(f"udpout://127.0.0.1:{link}", scenario=scenario, system_id=system_id):
        service = build_service(cfg)
        task = asyncio.create_task(service.run(), name=f"sard sysid {system_id}")
        try:
            yield service
        finally:
            service.stop()
            await asyncio.wait_for(task, timeout=20)


async def _health(service: Service) -> dict[str, Any]:
    url = f"http://127.0.0.1:{service.health_port}/healthz"
    async with aiohttp.ClientSession() as http, http.get(url) as resp:
        doc: dict[str, Any] = await resp.json()
        return doc


async def test_a_live_service_publishes_status_persons_and_snapshots(
    model: str, tmp_path: Path, frames: Path, broker: Mosquitto
) -> None:
    schema = json.loads(await asyncio.to_thread(SCHEMA_PATH.read_text, "utf-8"))
    topics = ("sard/+/status", "sard/+/person", "sard/+/snapshot")
    async with Collector(broker.port, topics) as rx:
        await wait_for(lambda: rx.subscribed, 10, "the subscription")
        async with live(tmp_path / "a", frames, model, broker, system_id=7,
                        origin=Origin()) as service:  # fmt: skip
            await wait_for(lambda: rx.on("sard/sysid-7/snapshot"), 60, "a snapshot")
            await wait_for(lambda: len(rx.on("sard/sysid-7/person")) >= 3, 20, "updates")
            health = await _health(service)
            metrics = service.metrics
        await wait_for(lambda: len(rx.on("sard/sysid-7/status")) >= 2, 10, "offline")
    await asyncio.get_running_loop().shutdown_default_executor()
    status = [json.loads(p) for p in rx.on("sard/sysid-7/status")]
    assert status[0]["state"] == "online" and status[-1]["state"] == "offline"
    persons = [json.loads(p) for p in rx.on("sard/sysid-7/person")]
    for doc in persons:
        jsonschema.validate(doc, schema)  # the webhook's document, image null
        assert doc["image"] is None and doc["fix"] is not None and doc["fix"]["sigma_m"] > 0
    assert len({d["alert_id"] for d in persons}) == len(persons)  # each message its own id
    # one update per track per person_interval_s (1 s) although frames come every 0.5 s
    for track in {d["track_id"] for d in persons}:
        times = [datetime.fromisoformat(d["timestamp"]) for d in persons if d["track_id"] == track]
        gaps = [(b - a).total_seconds() for a, b in itertools.pairwise(times)]
        assert all(g >= 0.95 for g in gaps), gaps
    jpeg = rx.on("sard/sysid-7/snapshot")[0]
    assert jpeg[:3] == b"\xff\xd8\xff"
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and image.shape[1] == 640
    check = next(c for c in health["checks"] if c["name"] == "mqtt")
    assert check["level"] == "ok" and "as sysid-7" in check["reason"], check
    assert metrics.value("sard_mqtt_messages_total", topic="person") >= 2


async def test_three_drones_on_one_broker_merge_into_one_list(
    model: str, tmp_path: Path, frames: Path, broker: Mosquitto
) -> None:
    """Drones 1 and 2 hover over the same spot and see the same person; drone 3 is a
    kilometre away and sees another. The fleet: two persons, one with both sightings."""
    state = FleetState()
    subscribed = asyncio.Event()
    fleet = asyncio.create_task(
        subscribe(MqttConfig(port=broker.port, retry_max_s=1.0), state, subscribed=subscribed),
        name="sard fleet subscriber",
    )
    try:
        await asyncio.wait_for(subscribed.wait(), 10)
        near = Origin()
        beside = Origin(lat_deg=near.lat_deg + 1.0 / 111_195)  # 1 m north
        far = Origin(lat_deg=near.lat_deg + 0.01)  # 1.1 km north
        async with AsyncExitStack() as stack:
            for sysid, origin in ((1, near), (2, beside), (3, far)):
                await stack.enter_async_context(
                    live(tmp_path / f"d{sysid}", frames, model, broker, system_id=sysid,
                         origin=origin)
                )  # fmt: skip
            await wait_for(
                lambda: {s.vehicle for s in state.sightings.values() if s.located}
                == {"sysid-1", "sysid-2", "sysid-3"},
                120, "a located person from every drone",
            )  # fmt: skip
        await wait_for(lambda: set(state.status.values()) == {"offline"}, 10, "offline, all")
        async with serving(state, "127.0.0.1", 0) as port, aiohttp.ClientSession() as http:
            async with http.get(f"http://127.0.0.1:{port}/persons") as resp:
                doc = await resp.json()
            async with http.get(f"http://127.0.0.1:{port}/") as resp:
                page = await resp.text()
    finally:
        fleet.cancel()
        await asyncio.gather(fleet, return_exceptions=True)
    await asyncio.get_running_loop().shutdown_default_executor()
    assert "<svg" in page
    persons = doc["persons"]
    assert doc["vehicles"] == {"sysid-1": "offline", "sysid-2": "offline", "sysid-3": "offline"}, (
        doc
    )
    by_drones = sorted(tuple(p["vehicles"]) for p in persons)
    assert by_drones == [("sysid-1", "sysid-2"), ("sysid-3",)], persons
    both = next(p for p in persons if len(p["vehicles"]) == 2)
    assert {s["vehicle"] for s in both["sightings"]} == {"sysid-1", "sysid-2"}
