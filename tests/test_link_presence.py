"""What a ground station sees of sard at work (`sard.mavlink.presence`): its heartbeat's status,
ONBOARD_COMPUTER_STATUS and NAMED_VALUE_INT/FLOAT, from sard's own component, at the fake
autopilot over real MAVLink/UDP on 127.0.0.1; and the companion's readings from /proc."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
from pathlib import Path

import pytest
from link_support import fake_fixture, hub_fixture

from sard.config.link import MavlinkConfig
from sard.config.load import parse_config
from sard.errors import ConfigError
from sard.health import Check, HealthReport
from sard.health.computer import ComputerProbe
from sard.mavlink.presence import FPS, PERSONS, Presence
from sard.service.health import mav_state
from sard.telemetry import TelemetryHub
from sard.telemetry.identity import MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MAV_STATE_STANDBY
from sitl.autopilot import FakeAutopilot, wait_for

SARD = (1, 191)
STAT = "cpu  100 0 100 800 0 0 0 0\ncpu0 50 0 50 400 0 0 0 0\ncpu1 50 0 50 400 0 0 0 0\n"
STAT2 = "cpu  200 0 200 1400 0 0 0 0\ncpu0 150 0 50 400 0 0 0 0\ncpu1 50 0 150 1000 0 0 0 0\n"


def _machine(root: Path, stat: str) -> None:
    (root / "proc").mkdir(exist_ok=True)
    (root / "proc/uptime").write_text("1234.56 999.0\n")
    (root / "proc/stat").write_text(stat)
    (root / "proc/meminfo").write_text("MemTotal: 4096000 kB\nMemAvailable: 1024000 kB\n")
    for n, milli in ((0, 51234), (1, 47600)):
        zone = root / f"sys/class/thermal/thermal_zone{n}"
        zone.mkdir(parents=True, exist_ok=True)
        (zone / "temp").write_text(f"{milli}\n")


def test_the_probe_reads_load_memory_and_temperatures(tmp_path: Path) -> None:
    _machine(tmp_path, STAT)
    probe = ComputerProbe(tmp_path)
    first = probe.read()
    assert first.cpu_percent == () and first.cpu_total_percent is None  # a load needs two reads
    (tmp_path / "proc/stat").write_text(STAT2)
    s = probe.read()
    assert s.uptime_s == pytest.approx(1234.56)
    assert s.cpu_percent == (100, 14)  # cpu0: 100 of 100 jiffies busy; cpu1: 100 of 700
    assert s.cpu_total_percent == 25  # 200 of 800
    assert (s.ram_total_mib, s.ram_used_mib) == (4000, 3000)
    assert s.temperatures_c == (51, 48)


def test_an_empty_machine_reads_as_unknown(tmp_path: Path) -> None:
    s = ComputerProbe(tmp_path).read()
    assert (s.uptime_s, s.ram_total_mib, s.cpu_percent, s.temperatures_c) == (None, None, (), ())


def test_heartbeat_status_follows_readiness_and_health() -> None:
    ok = HealthReport((Check.ok("model"), Check.ok("link")))
    degraded = HealthReport((Check.ok("model"), Check.degraded("link", "stale streams: gps")))
    failed = HealthReport((Check.failed("camera", "gone"),))
    assert mav_state(failed, ready=False) == MAV_STATE_STANDBY
    assert mav_state(ok, ready=True) == MAV_STATE_ACTIVE
    assert mav_state(degraded, ready=True) == MAV_STATE_CRITICAL
    assert mav_state(failed, ready=True) == MAV_STATE_CRITICAL


@pytest.mark.parametrize("key", ["computer_status_interval_s", "named_value_interval_s"])
def test_faster_than_1_hz_is_refused(key: str) -> None:
    with pytest.raises(ConfigError, match="at most once a second"):
        parse_config({"mavlink": {key: 0.5}})
    assert getattr(parse_config({"mavlink": {key: 0}}).mavlink, key) == 0


# --------------------------------------------------------------------------- over MAVLink
fake = fake_fixture()
hub = hub_fixture()


@pytest.mark.e2e
async def test_status_and_named_values_arrive_from_sards_component(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    state = [MAV_STATE_ACTIVE]
    frames = [0]
    cfg = MavlinkConfig(computer_status_interval_s=1.0, named_value_interval_s=1.0)
    presence = Presence(
        hub, cfg, status=lambda: state[0], persons=lambda: 3, frames=lambda: frames[0]
    )
    task = asyncio.create_task(presence.run())
    try:
        await wait_for(lambda: len(fake.computer_status) >= 2, 5.0, "two ONBOARD_COMPUTER_STATUS")
        frames[0] = 40
        await wait_for(
            lambda: any(v.name == FPS and v.value > 0 for v in fake.named_values), 4.0, "SARD_FPS"
        )
        beats = [h.system_status for h in fake.heartbeats if h.source == SARD]
        assert beats and beats[-1] == MAV_STATE_ACTIVE
        state[0] = MAV_STATE_CRITICAL
        await wait_for(
            lambda: (
                [h for h in fake.heartbeats if h.source == SARD][-1].system_status
                == MAV_STATE_CRITICAL
            ),
            3.5,
            "a CRITICAL heartbeat",
        )
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    status = fake.computer_status
    assert {c.source for c in status} == {SARD}
    times = [c.t for c in status]
    assert all(b - a >= 0.9 for a, b in itertools.pairwise(times))  # ≤ 1 Hz
    last = status[-1].fields
    assert last["uptime"] > 0 and last["ram_total"] > 0 and len(last["cpu_cores"]) == 8
    named = fake.named_values
    assert {v.source for v in named} == {SARD}
    persons = [v for v in named if v.name == PERSONS]
    assert persons and all(v.kind == "int" and v.value == 3 for v in persons)
    assert all(v.kind == "float" for v in named if v.name == FPS)
    assert all(len(v.name) <= 10 for v in named)
