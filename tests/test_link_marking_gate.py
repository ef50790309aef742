"""The marking gate (the operator's switch, armed, the flight mode) and sard's parameters
through the PARAM protocol, against the fake autopilot; a ground station's messages go to
sard's component through the fake's routing (`FakeAutopilot.gcs_send`)."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Any

import pytest
from link_support import MARKABLE, POSITION, connected_hub, fake_fixture, hub_fixture
from pymavlink.dialects.v20 import ardupilotmega as mav2

from sard.config import SardConfig
from sard.config.geo import GeoConfig
from sard.config.link import MavlinkConfig
from sard.health import Metrics
from sard.mavlink import MavlinkOut
from sard.mavlink.marking import MAV_CMD_DO_SET_ROI_LOCATION, MAV_CMD_DO_SET_ROI_NONE
from sard.mavlink.params import PARAMS, ParamService, RuntimeSettings, refusal
from sard.mavlink.rcswitch import RC_STALE_S, rc_refusal
from sard.service.launch import LaunchGuard
from sard.service.preflight import preflight
from sard.service.wiring import MavlinkReporter, ground_alt_above_home
from sard.telemetry import TelemetryHub
from sard.telemetry.raw import Raw
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.scenario import Scenario

FIX = (50.2950123, 18.6741234)
SARD = (1, 191)
"""sard's parameters' component (MAVSDK's server component for a companion computer)."""
ALT_HOLD = 2
"""ArduCopter's ALT_HOLD custom mode (MAVSDK: ALTCTL): a pilot flying by hand."""

fake = fake_fixture(scenario=Scenario(arm_at_s=0.0))
hub = hub_fixture(ready=MARKABLE)


def roi_commands(fake: FakeAutopilot) -> int:
    return sum(1 for c in fake.commands if c.command == MAV_CMD_DO_SET_ROI_LOCATION)


@contextlib.asynccontextmanager
async def served(hub: TelemetryHub, settings: RuntimeSettings) -> AsyncIterator[ParamService]:
    params = ParamService(hub, settings)
    task = asyncio.create_task(params.run(), name="mavlink params")
    try:
        await asyncio.wait_for(params.ready.wait(), 5.0)
        yield params
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def param_set(fake: FakeAutopilot, name: str, value: float) -> None:
    fake.gcs_send(
        mav2.MAVLink_param_set_message(*SARD, name.encode(), value, mav2.MAV_PARAM_TYPE_REAL32)
    )


def last_value(fake: FakeAutopilot, name: str) -> float | None:
    values = [p.value for p in fake.param_values if p.name == name and p.source == SARD]
    return values[-1] if values else None


@pytest.mark.e2e
async def test_marking_waits_for_the_operators_switch(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    """Issue 24: marking acted as soon as it was configured. Now `SARD_MARK` (0 by default), a
    parameter of sard's component that a ground station lists and sets, must be 1."""
    settings = RuntimeSettings(mark=False, statustext=True, threshold=0.25)
    refused: list[str] = []
    out = MavlinkOut(
        hub,
        MavlinkConfig(mark="roi", statustext_interval_s=0.0),
        settings=settings,
        on_mark=lambda o: refused.append(str(o.reason)),
    )
    async with served(hub, settings):
        first = await out.report_person(*FIX, 0.9, track_id=1)
        again = await out.report_person(*FIX, 0.9, track_id=1)
        assert first.mark is not None and first.mark.reason == "switch_off"
        assert again.mark is not None and again.mark.reason == "switch_off"
        assert refused == ["switch_off"]  # once per track and reason
        assert out.stats.marks_refused == 1 and roi_commands(fake) == 0

        fake.gcs_send(mav2.MAVLink_param_request_list_message(*SARD))
        names = {p.name for p in PARAMS}
        await wait_for(
            lambda: names <= {p.name for p in fake.param_values if p.source == SARD},
            5.0,
            "sard's parameters listed",
        )
        assert last_value(fake, "SARD_MARK") == 0.0
        param_set(fake, "SARD_MARK", 1.0)
        await wait_for(lambda: settings.mark, 5.0, "SARD_MARK set by the ground station")
        await wait_for(lambda: last_value(fake, "SARD_MARK") == 1.0, 5.0, "the new value echoed")
        marked = await out.report_person(*FIX, 0.9, track_id=1)
    assert marked.mark is not None and marked.mark.ok, marked.mark
    assert roi_commands(fake) == 1


@pytest.mark.e2e
async def test_a_param_set_out_of_bounds_is_refused(hub: TelemetryHub, fake: FakeAutopilot) -> None:
    settings = RuntimeSettings(mark=False, statustext=True, threshold=0.25)
    async with served(hub, settings) as params:
        param_set(fake, "SARD_THRESH", 5.0)
        param_set(fake, "SARD_MARK", 0.5)
        await wait_for(lambda: params.refused == 2, 5.0, "two refusals")
        await wait_for(
            lambda: last_value(fake, "SARD_THRESH") == 0.25, 5.0, "the old threshold echoed"
        )
        assert (settings.threshold, settings.mark) == (0.25, False)
        param_set(fake, "SARD_THRESH", 0.5)
        await wait_for(lambda: settings.threshold == 0.5, 5.0, "a threshold within bounds")
        param_set(fake, "SARD_STXT", 0.0)
        await wait_for(lambda: not settings.statustext, 5.0, "STATUSTEXT off")
    out = MavlinkOut(hub, MavlinkConfig(), settings=settings)
    quiet = await out.report_person(*FIX, 0.9, track_id=2)
    assert not quiet.sent and quiet.skipped == "statustext off"


@pytest.mark.e2e
async def test_marking_refused_when_disarmed() -> None:
    grounded = Scenario(arm_at_s=1e6)
    with FakeAutopilot(f"udpout://127.0.0.1:{free_udp_port()}", scenario=grounded) as fake:
        async with connected_hub(fake, ready=POSITION) as hub:
            await wait_for(lambda: hub.armed is False, 5.0, "the disarmed state")
            out = MavlinkOut(hub, MavlinkConfig(mark="waypoint", mark_enabled=True))
            outcome = await out.report_person(*FIX, 0.9, track_id=3)
    assert outcome.mark is not None and outcome.mark.reason == "disarmed"
    assert fake.uploads == [] and out.stats.marks_refused == 1


@pytest.mark.e2e
async def test_marking_refused_in_a_mode_not_whitelisted(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    fake.custom_mode = ALT_HOLD
    await wait_for(lambda: hub.state().flight_mode == "ALTCTL", 5.0, "ALT_HOLD at the hub")
    out = MavlinkOut(hub, MavlinkConfig(mark="roi", mark_enabled=True, statustext_interval_s=0))
    refused = await out.report_person(*FIX, 0.9, track_id=4)
    assert refused.mark is not None and refused.mark.reason == "mode"
    assert "ALTCTL" in refused.mark.detail and roi_commands(fake) == 0
    fake.custom_mode = None  # back to LOITER (MAVSDK: HOLD)
    await wait_for(lambda: hub.state().flight_mode == "HOLD", 5.0, "LOITER at the hub")
    marked = await out.report_person(*FIX, 0.9, track_id=4)
    assert marked.mark is not None and marked.mark.ok and roi_commands(fake) == 1


@pytest.mark.e2e
async def test_switching_marking_off_clears_the_roi(hub: TelemetryHub, fake: FakeAutopilot) -> None:
    settings = RuntimeSettings(mark=True, statustext=True, threshold=0.25)
    out = MavlinkOut(hub, MavlinkConfig(mark="roi", mark_roi_clear_s=3600), settings=settings)
    marks = asyncio.create_task(out.run_marks(), name="mavlink marks")
    try:
        marked = await out.report_person(*FIX, 0.9, track_id=5)
        assert marked.mark is not None and marked.mark.ok and roi_commands(fake) == 1
        settings.values["SARD_MARK"] = 0.0  # what a ground station's PARAM_SET does
        await wait_for(
            lambda: any(c.command == MAV_CMD_DO_SET_ROI_NONE for c in fake.commands),
            5.0,
            "the ROI cleared when the operator switched marking off",
        )
    finally:
        marks.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await marks


@pytest.mark.e2e
async def test_the_daemons_reporter_serves_the_threshold(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    """`sard run`'s reporter serves the parameters; the detector reads SARD_THRESH per frame."""
    cfg = SardConfig()
    metrics = Metrics()
    reporter = MavlinkReporter(hub, cfg, LaunchGuard(hub, cfg.alerts), metrics)
    task = asyncio.create_task(reporter.run(), name="mavlink marks")
    try:
        await asyncio.wait_for(reporter.params.ready.wait(), 5.0)
        assert reporter.score_threshold() == cfg.detect.conf
        param_set(fake, "SARD_THRESH", 0.6)
        await wait_for(
            lambda: reporter.score_threshold() == pytest.approx(0.6), 5.0, "the new threshold"
        )
        param_set(fake, "SARD_THRESH", 0.0)
        await wait_for(
            lambda: metrics.value("sard_params_refused_total", param="SARD_THRESH") == 1,
            5.0,
            "the refusal counted",
        )
        assert reporter.score_threshold() == pytest.approx(0.6)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def test_the_mark_altitude_is_the_targets_ground_above_home() -> None:
    assert ground_alt_above_home(GeoConfig(), 312.0) == 0.0  # relative: ground at home's
    amsl = GeoConfig(datum="amsl", ground_elevation_m=300.0)
    assert ground_alt_above_home(amsl, 312.0) == pytest.approx(-12.0)
    assert ground_alt_above_home(amsl, None) == 0.0


def test_bounds() -> None:
    spec = {p.name: p for p in PARAMS}
    assert refusal(spec["SARD_THRESH"], 0.3) is None
    assert refusal(spec["SARD_THRESH"], 0.0) is not None
    assert refusal(spec["SARD_THRESH"], float("nan")) is not None
    assert refusal(spec["SARD_MARK"], 1.0) is None and refusal(spec["SARD_MARK"], 2.0)
    assert all(len(p.name) <= 16 for p in PARAMS)
    cfg = SardConfig()
    assert cfg.mavlink.mark == "none" and not cfg.mavlink.mark_enabled  # off, twice, by default


RC_SWITCH = 7


@pytest.mark.e2e
async def test_the_pilots_rc_switch_gates_marking_on_stock_ardupilot() -> None:
    """``mavlink.mark_rc_channel``: marking also needs the pilot's switch high in RC_CHANNELS.
    The ArduPilot profile streams nothing unasked, so the switch is only seen because the hub
    asks for RC_CHANNELS (REQUEST_DATA_STREAM's RC group / SET_MESSAGE_INTERVAL)."""
    vehicle = Scenario(arm_at_s=0.0)
    url = f"udpout://127.0.0.1:{free_udp_port()}"
    with FakeAutopilot(url, scenario=vehicle, profile="ardupilot") as fake:
        fake.set_rc(RC_SWITCH, 1000)
        async with connected_hub(fake, ready=MARKABLE, rc=True) as hub:
            await wait_for(lambda: hub.rc is not None, 8.0, "RC_CHANNELS asked for and heard")
            refused: list[str] = []
            config = MavlinkConfig(mark="roi", mark_enabled=True, mark_rc_channel=RC_SWITCH,
                                   statustext_interval_s=0.0)  # fmt: skip
            out = MavlinkOut(hub, config, on_mark=lambda o: refused.append(str(o.reason)))
            low = await out.report_person(*FIX, 0.9, track_id=5)
            assert low.mark is not None and low.mark.reason == "rc_switch", low.mark
            assert "RC channel 7 at 1000 µs, below 1700" in low.mark.detail
            assert roi_commands(fake) == 0 and refused == ["rc_switch"]

            fake.set_rc(RC_SWITCH, 1900)

            def high() -> bool:
                raw = None if hub.rc is None else hub.rc[1]
                return raw is not None and raw.fields.get(f"chan{RC_SWITCH}_raw") == 1900

            await wait_for(high, 5.0, "the switch up at the hub")
            marked = await out.report_person(*FIX, 0.9, track_id=5)
    assert marked.mark is not None and marked.mark.ok, marked.mark
    assert roi_commands(fake) == 1


def test_what_the_rc_switch_cannot_see_is_off() -> None:
    def rc(fields: dict[str, Any], at: float = 10.0) -> tuple[float, Raw]:
        return at, Raw("RC_CHANNELS", (1, 1), fields)

    up = {"chancount": 8, "chan7_raw": 1800}
    assert rc_refusal(rc(up), 7, 1700, now=10.5) is None
    assert rc_refusal(rc(up), 7, 1800, now=10.5) is None  # at the threshold: allowed
    assert "below 1900" in str(rc_refusal(rc(up), 7, 1900, now=10.5))
    assert "unknown" in str(rc_refusal(None, 7, 1700, now=10.5))
    assert "s old" in str(rc_refusal(rc(up), 7, 1700, now=10.0 + RC_STALE_S + 0.1))
    assert "unreadable" in str(rc_refusal((10.0, None), 7, 1700, now=10.5))
    for fields in (
        {"chancount": 6, "chan7_raw": 1800},
        {"chancount": 8, "chan7_raw": 65535},
        {"chancount": 8, "chan7_raw": 0},
        {"chancount": 8},
        {"chan7_raw": "1800"},
    ):
        why = rc_refusal(rc(fields), 7, 1700, now=10.5)
        assert why is not None and "not among the receiver's" in why, fields


def test_an_rc_switch_with_marking_off_is_a_warning() -> None:
    def warned(**mavlink: object) -> list[str]:
        got = preflight(SardConfig.model_validate({"mavlink": mavlink}))
        return [w for w in got.warnings if w.startswith("mavlink.")]

    assert warned(mark_rc_channel=7) == [
        'mavlink.mark_rc_channel: channel 7 has no effect: mavlink.mark is "none" (nothing is '
        "marked)"
    ]
    assert warned(mark="roi", mark_rc_channel=7) == warned() == []
