"""The MQTT publisher against a real Mosquitto (started by the test on loopback): the durable
queue through a broker outage and a restart of sard (none lost, in order), the retained status
and the broker's last will for a connection that dies without a goodbye."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mqtt_support import Collector, Mosquitto, running_broker, tls_and_users
from pydantic import SecretStr

from sard.alerts.durable import StoreDown
from sard.config import parse_config, read_secret
from sard.config.mqtt import MqttConfig
from sard.health import Metrics
from sard.mqtt.publisher import Publisher
from sard.mqtt.queue import Message, MqttQueue
from sard.service.mqtt import MqttSink
from sard.telemetry.hub import TelemetryHub
from sitl.autopilot import wait_for

pytestmark = pytest.mark.integrations


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Mosquitto]:
    yield from running_broker(tmp_path / "broker")


def _messages(first: int, n: int) -> list[Message]:
    return [
        Message("sard/v1/person", json.dumps({"n": i}).encode(), time.time(), f"alert_{i:011x}")
        for i in range(first, first + n)
    ]


async def _publishing(publisher: Publisher, vehicle: str) -> asyncio.Task[None]:
    return asyncio.create_task(publisher.run(vehicle), name="publisher under test")


async def _stop(task: asyncio.Task[None]) -> None:
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)


async def test_a_broker_outage_and_a_restart_lose_nothing(
    broker: Mosquitto, tmp_path: Path
) -> None:
    cfg = MqttConfig(enabled=True, port=broker.port, retry_max_s=0.5, max_queued=1000)
    state = tmp_path / "state"
    async with Collector(broker.port, ("sard/+/person",), identifier="ground") as rx:
        await wait_for(lambda: rx.subscribed, 10, "the ground's subscription")
        queue = MqttQueue(state, max_queued=cfg.max_queued)
        await queue.open()
        publisher = Publisher(cfg, queue)
        task = await _publishing(publisher, "v1")
        await queue.add(_messages(0, 3))
        publisher.wakeup.set()
        await wait_for(lambda: len(rx.on("sard/v1/person")) == 3, 10, "the first three")
        # the broker goes away; sard keeps queueing
        await asyncio.to_thread(broker.stop)
        await wait_for(lambda: not publisher.state().connected, 10, "the outage noticed")
        await queue.add(_messages(3, 20))
        publisher.wakeup.set()
        assert queue.queued == 20
        # …and sard restarts during the outage: the queue is on disk
        await _stop(task)
        await queue.close()
        queue = MqttQueue(state, max_queued=cfg.max_queued)
        await queue.open()
        assert queue.queued == 20
        publisher = Publisher(cfg, queue)
        task = await _publishing(publisher, "v1")
        await queue.add(_messages(23, 2))
        await asyncio.to_thread(broker.start)
        try:
            await wait_for(lambda: len(rx.on("sard/v1/person")) >= 25, 20, "every message")
            await wait_for(lambda: queue.queued == 0, 10, "the queue emptied")
        finally:
            await _stop(task)
            await queue.close()
    got = [json.loads(p)["n"] for p in rx.on("sard/v1/person")]
    # QoS 1 is at least once: one in flight when the broker stopped may come again (the
    # reader deduplicates on alert_id); none lost, in order
    assert list(dict.fromkeys(got)) == list(range(25)), got


async def test_a_full_queue_drops_the_oldest_and_counts_them(tmp_path: Path) -> None:
    queue = MqttQueue(tmp_path, max_queued=10)
    await queue.open()
    try:
        await queue.add(_messages(0, 15))
        assert (queue.queued, queue.trimmed) == (10, 5)
        assert [json.loads(m.payload)["n"] for m in await queue.head(100)] == list(range(5, 15))
    finally:
        await queue.close()


CHILD = """
import asyncio, sys
from pathlib import Path
from sard.alerts.durable import StoreDown
from sard.config import parse_config, read_secret
from sard.config.mqtt import MqttConfig
from sard.health import Metrics
from sard.mqtt.publisher import Publisher
from sard.mqtt.queue import MqttQueue

async def main():
    queue = MqttQueue(Path(sys.argv[2]), max_queued=10)
    await queue.open()
    await Publisher(MqttConfig(enabled=True, port=int(sys.argv[1])), queue).run("doomed")

asyncio.run(main())
"""


async def test_status_is_retained_and_the_last_will_says_offline(
    broker: Mosquitto, tmp_path: Path
) -> None:
    child = await asyncio.create_subprocess_exec(
        sys.executable, "-c", CHILD, str(broker.port), str(tmp_path / "child"),
        env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])},
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        async with Collector(broker.port, ("sard/doomed/status",)) as rx:
            await wait_for(lambda: rx.messages, 20, "the status")
            # a subscriber that comes later still learns it: retained
            async with Collector(broker.port, ("sard/doomed/status",)) as late:
                await wait_for(lambda: late.messages, 10, "the retained status")
            _, payload, retain = late.messages[0]
            assert retain and json.loads(payload)["state"] == "online"
            child.send_signal(signal.SIGKILL)  # no DISCONNECT: the broker's will speaks
            await child.wait()
            await wait_for(lambda: len(rx.messages) >= 2, 10, "the last will")
        doc = json.loads(rx.messages[-1][1])
        assert (doc["vehicle"], doc["state"]) == ("doomed", "offline")
        async with Collector(broker.port, ("sard/doomed/status",)) as after:
            await wait_for(lambda: after.messages, 10, "the retained will")
        assert json.loads(after.messages[0][1])["state"] == "offline"
    finally:
        if child.returncode is None:
            child.kill()
            await child.wait()


async def test_health_says_the_broker_is_down_with_age_and_queue(
    broker: Mosquitto, tmp_path: Path
) -> None:
    cfg = parse_config({
        "service": {"state_dir": str(tmp_path / "state")},
        "mqtt": {"enabled": True, "port": broker.port, "vehicle_id": "v9", "retry_max_s": 0.5},
    })  # fmt: skip
    metrics = Metrics()
    sink = MqttSink(cfg, TelemetryHub(cfg.telemetry), metrics, model=lambda: "m")
    await asyncio.to_thread(broker.stop)
    task = asyncio.create_task(sink.run(), name="mqtt sink under test")
    try:
        await wait_for(lambda: sink.checks()[0].level == "degraded", 10, "degraded")
        await sink.queue.add(_messages(0, 3))
        reason = sink.checks()[0].reason
        assert re.fullmatch(
            rf"broker 127\.0\.0\.1:{broker.port} down for \d+ s \(.+\); 3 queued, oldest \d+ s",
            reason,
        ), reason
        await wait_for(lambda: metrics.value("sard_mqtt_queued") == 3, 5, "the gauge")
        await asyncio.to_thread(broker.start)
        await wait_for(lambda: sink.checks()[0].level == "ok", 20, "ok again")
        sink.publisher.wakeup.set()
        await wait_for(lambda: sink.queue.queued == 0, 10, "delivered")
        await wait_for(
            lambda: metrics.value("sard_mqtt_messages_total", topic="person") == 3, 5, "counted"
        )
        assert "connected to" in sink.checks()[0].reason and "as v9" in sink.checks()[0].reason
    finally:
        await _stop(task)


async def test_tls_and_a_password_from_the_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A broker that speaks only TLS and refuses anonymous clients: the password from
    ``$SARD_MQTT_PASSWORD`` (as `build_service` reads it), the CA from ``mqtt.ca_file``."""
    extra = await asyncio.to_thread(tls_and_users, tmp_path / "pki", "drone1", "s3cret")
    broker = Mosquitto(tmp_path / "broker", extra)
    await asyncio.to_thread(broker.start)
    monkeypatch.setenv("SARD_MQTT_PASSWORD", "s3cret")
    try:
        base = {"enabled": True, "port": broker.port, "tls": True, "retry_max_s": 0.5,
                "ca_file": str(tmp_path / "pki" / "ca.pem")}  # fmt: skip

        async def attempt(password: SecretStr | None, connects: bool) -> None:
            cfg = MqttConfig(**base, username="drone1")
            queue = MqttQueue(tmp_path / f"state-{connects}", max_queued=10)
            await queue.open()
            publisher = Publisher(cfg, queue, password=password)
            task = await _publishing(publisher, "v1")
            try:
                if connects:
                    await wait_for(lambda: publisher.state().connected, 20, "connected")
                else:
                    await wait_for(lambda: publisher.state().last_error, 20, "refused")
                    assert not publisher.state().connected
            finally:
                await _stop(task)
                await queue.close()

        await attempt(read_secret("mqtt_password"), True)
        await attempt(SecretStr("wrong"), False)
    finally:
        await asyncio.to_thread(broker.stop)


async def test_a_queue_whose_disk_fails_is_degraded_then_recovers(tmp_path: Path) -> None:
    blocked = tmp_path / "state"
    await asyncio.to_thread(blocked.write_text, "not a directory")  # the state dir is a file
    queue = MqttQueue(blocked, max_queued=10)
    await queue.open()  # never raises on the disk
    try:
        assert queue.degraded is not None and "storage error" in queue.degraded
        with pytest.raises(StoreDown):
            await queue.add(_messages(0, 1))
        await asyncio.to_thread(blocked.unlink)
        await asyncio.to_thread(blocked.mkdir)
        await queue.add(_messages(0, 2))
        assert queue.queued == 2
        assert queue.degraded is None
    finally:
        await queue.close()


def test_preflight_names_a_ca_bundle_that_does_not_load_or_is_unused(tmp_path: Path) -> None:
    """`sard check` and `sard run` see a bad ``mqtt.ca_file`` before the first connection in
    flight would (a real CA made by `make_pki`, and a file that is not PEM)."""
    from tls_support import make_pki

    from sard.service.preflight import preflight

    pki = make_pki(tmp_path)
    not_pem = tmp_path / "ca.txt"
    not_pem.write_text("not a certificate\n")

    def found(**mqtt: object) -> tuple[list[str], list[str]]:
        got = preflight(parse_config({"mqtt": {"enabled": True, **mqtt}}))
        return ([e for e in got.errors if e.startswith("mqtt.")],
                [w for w in got.warnings if w.startswith("mqtt.")])  # fmt: skip

    assert found(tls=True, ca_file=str(pki.ca)) == ([], [])
    [missing], _ = found(tls=True, ca_file=str(tmp_path / "none.pem"))
    assert missing.startswith("mqtt.ca_file: cannot load") and "No such file" in missing
    [garbage], _ = found(tls=True, ca_file=str(not_pem))
    assert garbage.startswith("mqtt.ca_file: cannot load")
    assert found(tls=False, ca_file=str(pki.ca)) == (
        [], [f"mqtt.ca_file: {pki.ca} is not used: mqtt.tls is false"])  # fmt: skip
