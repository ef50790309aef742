"""Target marking: waypoint append (pure + over MAVLink) and ROI command, against the fake."""

from __future__ import annotations

import asyncio
import contextlib
import math
import re
import time
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from link_support import POSITION, connected_hub, fake_fixture, hub_fixture
from mavsdk.plugins.mission_raw import MissionItem

from sard.config.link import MavlinkConfig
from sard.mavlink import MavlinkOut
from sard.mavlink.marking import MAV_CMD_DO_SET_ROI_LOCATION, append_waypoint, degE7
from sard.telemetry import TelemetryHub
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.scenario import Scenario

FIX = (50.2950123, 18.6741234)
EXISTING: list[dict[str, Any]] = [
    {"frame": 3, "command": 22, "current": 1, "autocontinue": 1, "x": 0, "y": 0, "z": 20.0},
    {"frame": 3, "command": 16, "autocontinue": 1, "x": 502940000, "y": 186730000, "z": 30.0},
    {
        "frame": 3,
        "command": 16,
        "autocontinue": 1,
        "x": 502945000,
        "y": 186735000,
        "z": 35.0,
        "param1": 5.0,
    },
]


def _item(**kw: Any) -> MissionItem:
    return MissionItem(**kw)


items_st = st.lists(
    st.builds(
        _item,
        seq=st.integers(0, 100),
        frame=st.sampled_from([0, 3, 6]),
        command=st.sampled_from([16, 19, 22, 178]),
        current=st.integers(0, 1),
        autocontinue=st.integers(0, 1),
        x=st.integers(-900_000_000, 900_000_000),
        y=st.integers(-1_800_000_000, 1_800_000_000),
        z=st.floats(-100, 1000),
    ),
    max_size=20,
)


def _fields(it: MissionItem) -> tuple[Any, ...]:
    return (it.frame, it.command, it.autocontinue, it.x, it.y, it.z, it.param1)


@given(items=items_st, lat=st.floats(-90, 90), lon=st.floats(-180, 180))
def test_append_keeps_every_item_in_order(items: list[MissionItem], lat: float, lon: float) -> None:
    before = [_fields(it) for it in items]
    out = append_waypoint(items, lat, lon, 30.0, hold_s=10.0)
    assert [_fields(it) for it in out[:-1]] == before
    assert [_fields(it) for it in items] == before  # the input is not modified
    assert [it.seq for it in out] == list(range(len(out)))
    assert (out[-1].x, out[-1].y, out[-1].z, out[-1].command) == (degE7(lat), degE7(lon), 30.0, 16)
    assert sum(1 for it in out if it.current) >= 1


def test_ardupilot_empty_mission_gets_a_home_placeholder() -> None:
    out = append_waypoint([], *FIX, 25.0, hold_s=3.0, home=(50.29, 18.67))
    assert [it.command for it in out] == [16, 16] and out[0].x == degE7(50.29)
    assert out[0].current == 1 and out[1].param1 == 3.0


# --------------------------------------------------------------------------- over MAVLink
fake = fake_fixture(scenario=Scenario(arm_at_s=0.0))
hub = hub_fixture(ready=POSITION)


@pytest.mark.e2e
async def test_waypoint_appends_and_keeps_existing_items(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    fake.set_mission(EXISTING)
    before = fake.mission
    out = MavlinkOut(hub, MavlinkConfig(mark="waypoint", waypoint_hold_s=12.0))
    outcome = await out.report_person(*FIX, 0.9, sigma_m=2.0, track_id=5)
    assert outcome.mark is not None and outcome.mark.ok, outcome.mark
    after = fake.mission
    assert after[:3] == before
    wp = after[3]
    assert (wp["seq"], wp["command"], wp["frame"]) == (3, 16, 3)
    assert (wp["x"], wp["y"]) == (degE7(FIX[0]), degE7(FIX[1]))
    assert wp["param1"] == 12.0
    position = hub.latest_position()
    assert position is not None and abs(wp["z"] - position.alt_rel_m) < 2.0
    # the same track again: no second waypoint; the outcome went out as STATUSTEXT
    await out.report_person(*FIX, 0.9, track_id=5)
    assert len(fake.uploads) == 1
    assert (out.stats.marks_ok, out.stats.marks_failed) == (1, 0)
    await wait_for(
        lambda: any(t.text.startswith("SAR MARK waypoint ok trk 5") for t in fake.statustexts),
        3.0,
        "the waypoint's STATUSTEXT",
    )


@pytest.mark.e2e
async def test_no_upload_when_the_download_failed(hub: TelemetryHub, fake: FakeAutopilot) -> None:
    fake.set_mission(EXISTING)
    fake.fail_mission_download = True
    out = MavlinkOut(hub, MavlinkConfig(mark="waypoint"))
    outcome = await out.report_person(*FIX, 0.9, track_id=6)
    assert outcome.sent and outcome.mark is not None and not outcome.mark.ok
    assert "untouched" in outcome.mark.detail
    assert fake.uploads == [] and len(fake.mission) == 3
    assert out.stats.marks_failed == 1
    await wait_for(
        lambda: any("SAR MARK waypoint FAILED trk 6" in t.text for t in fake.statustexts),
        3.0,
        "the failed mark's STATUSTEXT",
    )


@pytest.mark.e2e
async def test_upload_refused_without_mission_int() -> None:
    with FakeAutopilot(f"udpout://127.0.0.1:{free_udp_port()}", mission_int=False) as fake:
        async with connected_hub(fake, ready=POSITION) as hub:
            out = MavlinkOut(hub, MavlinkConfig(mark="waypoint"))
            outcome = await out.report_person(*FIX, 0.9, track_id=7)
    assert outcome.mark is not None and not outcome.mark.ok
    assert "INT_MESSAGES_NOT_SUPPORTED" in outcome.mark.detail
    assert fake.uploads == []


@pytest.mark.e2e
async def test_roi_command_int_with_degE7_and_ack_checked(  # noqa: N802
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    out = MavlinkOut(hub, MavlinkConfig(mark="roi", statustext_global_interval_s=0.0))
    ok = await out.report_person(*FIX, 0.9, track_id=8)
    assert ok.mark is not None and ok.mark.ok
    [cmd] = [c for c in fake.commands if c.command == MAV_CMD_DO_SET_ROI_LOCATION]
    assert cmd.kind == "int" and cmd.frame == 3
    assert cmd.params[4:6] == [degE7(FIX[0]), degE7(FIX[1])]
    fake.command_results[MAV_CMD_DO_SET_ROI_LOCATION] = 2  # DENIED
    denied = await out.report_person(*FIX, 0.9, track_id=9)
    assert denied.mark is not None and not denied.mark.ok and "DENIED" in denied.mark.detail
    assert math.isfinite(cmd.t)


@pytest.mark.e2e
@pytest.mark.fault
async def test_a_slow_mission_transfer_never_holds_up_the_statustext(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    """Issue 17 item 8: with `mark = "waypoint"` and a slow transfer (80 items, 0.5 s each) no
    STATUSTEXT went out for 40 s. The daemon defers marking to `run_marks`, its own task."""
    fake.set_mission(EXISTING + [EXISTING[1]] * 15)  # 18 items at 0.5 s: a 9 s download
    fake.mission_item_delay_s = 0.5
    out = MavlinkOut(
        hub,
        MavlinkConfig(mark="waypoint", statustext_interval_s=0.0, statustext_global_interval_s=0.0),
    )
    marks = asyncio.create_task(out.run_marks(), name="mavlink marks")
    try:
        t0 = time.monotonic()
        first = await out.report_person(*FIX, 0.9, track_id=21, mark_now=False)
        await asyncio.sleep(0.5)  # the download is under way
        second = await out.report_person(FIX[0] + 1e-4, FIX[1], 0.8, track_id=22, mark_now=False)
        took = time.monotonic() - t0

        def both_texts() -> bool:
            texts = [t.text for t in fake.statustexts]
            return all(any(re.search(rf"\btrk {k}\b", t) for t in texts) for k in (21, 22))

        await wait_for(both_texts, 3.0, "both STATUSTEXTs at the autopilot")
        assert not fake.uploads  # the first mark is still downloading the mission
        await wait_for(lambda: len(fake.uploads) == 1, 30.0, "the first waypoint")
    finally:
        marks.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await marks
    assert first.sent and second.sent and first.mark is None and took < 2.0, took
