"""`sard fleet` as an operator runs it (a child process, a real Mosquitto), its usage errors,
and the `[mqtt]` section's strictness."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
from collections.abc import Iterator
from pathlib import Path

import aiohttp
import pytest
from mqtt_support import Mosquitto, running_broker

from sard.cli.main import main
from sard.config import parse_config
from sard.errors import ConfigError

REPO = Path(__file__).parents[1]


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Mosquitto]:
    yield from running_broker(tmp_path / "broker")


@pytest.mark.integrations
async def test_sard_fleet_serves_what_the_broker_carries(broker: Mosquitto) -> None:
    child = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sard", "fleet", "--broker", "127.0.0.1",
        "--broker-port", str(broker.port), "--port", "0",
        env={**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(REPO)},
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    try:
        assert child.stdout is not None
        try:
            line = (await asyncio.wait_for(child.stdout.readline(), 60)).decode()
        except TimeoutError:
            child.kill()
            assert child.stderr is not None
            raise AssertionError((await child.stderr.read()).decode()[-3000:]) from None
        assert line.startswith("sard fleet: http://127.0.0.1:"), line
        url = line.split()[2]
        async with aiohttp.ClientSession() as http:
            async with http.get(url + "persons") as resp:
                doc = await resp.json()
            async with http.get(url) as resp:
                assert resp.status == 200 and "<svg" in await resp.text()
        assert doc["persons"] == [] and doc["gate"] == 3.0
        child.send_signal(signal.SIGTERM)
        assert await asyncio.wait_for(child.wait(), 10) == 0
    finally:
        if child.returncode is None:
            child.kill()
            await child.wait()


@pytest.mark.parametrize(
    "argv", [["fleet", "--gate", "0"], ["fleet", "--gate", "nan"], ["fleet", "--port", "70000"]]
)
def test_bad_arguments_are_usage_errors(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    try:
        code = main(argv)
    except SystemExit as stop:  # argparse's own usage errors
        code = int(str(stop.code))
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize(
    ("section", "wrong"),
    [
        ({"vehicle_id": "a/b"}, "mqtt.vehicle_id"),
        ({"vehicle_id": "sard+"}, "mqtt.vehicle_id"),
        ({"port": 0}, "mqtt.port"),
        ({"password": "x"}, "mqtt.password"),  # secrets never in the file
        ({"max_queued": 10**9}, "mqtt.max_queued"),
    ],
)
def test_the_mqtt_section_is_strict(section: dict[str, object], wrong: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_config({"mqtt": section})
    assert any(line.startswith(wrong) for line in err.value.errors), err.value.errors
    assert json.dumps(parse_config({}).mqtt.model_dump())  # defaults: off, loopback
    assert not parse_config({}).mqtt.enabled and parse_config({}).mqtt.host == "127.0.0.1"
