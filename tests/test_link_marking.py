"""Target marking: the waypoint insert (pure + over MAVLink) and the ROI command, against the
fake; the gate and the operator's parameters are in tests/test_link_marking_gate.py."""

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
from link_support import MARKABLE, connected_hub, fake_fixture, hub_fixture
from mavsdk.plugins.mission_raw import MissionItem

from sard.config.link import MavlinkConfig
from sard.mavlink import MavlinkOut
from sard.mavlink.marking import MAV_CMD_DO_SET_ROI_LOCATION, MAV_CMD_DO_SET_ROI_NONE, degE7
from sard.mavlink.waypoint import TERMINAL, insert_index, insert_waypoint
from sard.telemetry import TelemetryHub
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.scenario import Scenario

FIX = (50.2950123, 18.6741234)
RTL = {"frame": 2, "command": 20, "autocontinue": 1}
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
HOME_ITEM = {"frame": 0, "command": 16, "autocontinue": 1, "x": 502940000, "y": 186730000}
SURVEY = [HOME_ITEM, *EXISTING, RTL]
"""An ArduPilot mission: home, take-off, two waypoints, RTL."""


def enabled(**kw: Any) -> MavlinkConfig:
    """The operator's switch on: what these tests mark with (the gate's own tests are apart)."""
    return MavlinkConfig(mark_enabled=True, **kw)


def _item(**kw: Any) -> MissionItem:
    return MissionItem(**kw)


items_st = st.lists(
    st.builds(
        _item,
        seq=st.integers(0, 100),
        frame=st.sampled_from([0, 2, 3, 6]),
        command=st.sampled_from([16, 19, 20, 21, 22, 85, 178, 189]),
        current=st.integers(0, 1),
        autocontinue=st.integers(0, 1),
        x=st.integers(-900_000_000, 900_000_000),
        y=st.integers(-1_800_000_000, 1_800_000_000),
        z=st.floats(-100, 1000),
    ),
    max_size=20,
)


def _fields(it: MissionItem | dict[str, Any]) -> tuple[Any, ...]:
    get = it.get if isinstance(it, dict) else lambda k, _d=None: getattr(it, k)
    return tuple(get(k, 0) for k in ("frame", "command", "autocontinue", "x", "y", "z", "param1"))


@given(
    items=items_st,
    current=st.integers(0, 25),
    lat=st.floats(-90, 90),
    lon=st.floats(-180, 180),
)
def test_insert_keeps_every_item_in_order_and_the_current_one(
    items: list[MissionItem], current: int, lat: float, lon: float
) -> None:
    before = [_fields(it) for it in items]
    out = insert_waypoint(items, lat, lon, 30.0, hold_s=10.0, current=current)
    new = out.items
    assert [_fields(it) for it in new[: out.seq] + new[out.seq + 1 :]] == before
    assert [_fields(it) for it in items] == before  # the input is not modified
    assert [it.seq for it in new] == list(range(len(new)))
    wp = new[out.seq]
    assert (wp.x, wp.y, wp.z, wp.command) == (degE7(lat), degE7(lon), 30.0, 16)
    # never after the landing: what follows is the landing sequence (RTL/LAND, or the mission's
    # last DO_LAND_START and what comes after it), or nothing
    tail = new[out.seq + 1 :]
    assert all(it.command in TERMINAL for it in tail) or tail[0].command == 189
    # exactly one item flagged current, and it is the item the vehicle was flying to
    assert [i for i, it in enumerate(new) if it.current] == [out.current]
    if items:
        assert _fields(new[out.current]) == _fields(items[min(current, len(items) - 1)])
        assert out.behind == (out.seq <= min(current, len(items) - 1))
    else:
        assert out.current == out.seq


def test_the_waypoint_goes_before_rtl_and_land_and_a_landing_sequence() -> None:
    def cmds(*commands: int) -> list[MissionItem]:
        return [MissionItem(seq=i, command=c) for i, c in enumerate(commands)]

    assert insert_index(cmds(16, 22, 16, 16, 20)) == 4  # … RTL
    assert insert_index(cmds(16, 22, 16, 21)) == 3  # … LAND
    assert insert_index(cmds(16, 22, 16, 189, 16, 21)) == 3  # … DO_LAND_START, approach, LAND
    assert insert_index(cmds(16, 22, 16)) == 3  # no landing: at the end
    assert insert_index([]) == 0


def test_ardupilot_empty_mission_gets_a_home_placeholder() -> None:
    out = insert_waypoint([], *FIX, 25.0, hold_s=3.0, current=0, home=(50.29, 18.67))
    assert [it.command for it in out.items] == [16, 16] and out.items[0].x == degE7(50.29)
    assert (out.seq, out.current) == (1, 1) and out.items[1].param1 == 3.0


# --------------------------------------------------------------------------- over MAVLink
fake = fake_fixture(scenario=Scenario(arm_at_s=0.0))
hub = hub_fixture(ready=MARKABLE)


@pytest.mark.e2e
async def test_waypoint_inserted_before_rtl_at_the_targets_ground(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    """Issue 24: the waypoint went after the RTL (never flown), at the vehicle's altitude."""
    fake.set_mission(SURVEY, current=2)
    before = fake.mission
    out = MavlinkOut(hub, enabled(mark="waypoint", waypoint_hold_s=12.0, waypoint_height_m=15.0))
    outcome = await out.report_person(*FIX, 0.9, sigma_m=2.0, track_id=5, alt_m=-3.5)
    assert outcome.mark is not None and outcome.mark.ok, outcome.mark
    after = fake.mission
    assert [_fields(it) for it in after[:4] + after[5:]] == [_fields(it) for it in before]
    wp = after[4]
    assert (wp["seq"], wp["command"], wp["frame"], after[5]["command"]) == (4, 16, 3, 20)
    assert (wp["x"], wp["y"]) == (degE7(FIX[0]), degE7(FIX[1]))
    assert (wp["param1"], wp["z"]) == (12.0, pytest.approx(-3.5 + 15.0))
    assert fake.mission_current == 2  # still flying to the same leg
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
async def test_an_autopilot_that_keeps_its_index_is_set_back_to_its_item(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    """ArduPilot keeps the current index over an upload: returning (current item: the RTL), the
    insert before the RTL would make it fly to the new waypoint; sard sets the RTL again."""
    fake.set_mission(SURVEY, current=4)
    out = MavlinkOut(hub, enabled(mark="waypoint"))
    outcome = await out.report_person(*FIX, 0.9, track_id=6)
    assert outcome.mark is not None and outcome.mark.ok, outcome.mark
    assert "behind the current item" in outcome.mark.detail
    assert [it["command"] for it in fake.mission][4:] == [16, 20]
    await wait_for(lambda: fake.mission_current == 5, 3.0, "the RTL current again")


@pytest.mark.e2e
async def test_px4_keeps_its_current_item() -> None:
    """PX4 takes the uploaded ``current`` flag as its new current item: sard flags the item the
    vehicle flies to (moved by the insert), never item 0 or a stale download flag."""
    px4 = Scenario(autopilot="px4", arm_at_s=0.0)
    with FakeAutopilot(f"udpout://127.0.0.1:{free_udp_port()}", scenario=px4) as fake:
        fake.set_mission([*EXISTING, RTL], current=3)  # returning: the RTL is current
        async with connected_hub(fake, ready=MARKABLE) as hub:
            out = MavlinkOut(hub, enabled(mark="waypoint"))
            outcome = await out.report_person(*FIX, 0.9, track_id=7)
            assert outcome.mark is not None and outcome.mark.ok, outcome.mark
            [upload] = fake.uploads
            assert [it["command"] for it in upload] == [22, 16, 16, 16, 20]
            assert [it["current"] for it in upload] == [0, 0, 0, 0, 1]
            assert fake.mission_current == 4
            fake.set_mission([*EXISTING, RTL], current=1)
            again = await out.report_person(FIX[0] + 1e-3, FIX[1], 0.9, track_id=8)
            assert again.mark is not None and again.mark.ok, again.mark
            assert fake.mission_current == 1 and fake.uploads[1][1]["current"] == 1


@pytest.mark.e2e
async def test_a_mission_changed_between_download_and_upload_is_not_overwritten(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    """Issue 24: a ground station's upload between sard's download and upload was lost."""
    fake.set_mission(SURVEY, current=2)
    gcs = [HOME_ITEM, EXISTING[0], {**EXISTING[1], "x": 502950000}, RTL]
    fake.gcs_upload_on_download(gcs)
    out = MavlinkOut(hub, enabled(mark="waypoint"))
    outcome = await out.report_person(*FIX, 0.9, track_id=9)
    assert outcome.mark is not None and not outcome.mark.ok
    assert outcome.mark.reason == "mission_changed" and "untouched" in outcome.mark.detail
    assert fake.uploads == [] and len(fake.gcs_uploads) == 1
    assert [_fields(it) for it in fake.mission] == [_fields(it) for it in gcs]
    assert (out.stats.marks_refused, out.stats.marks_failed) == (1, 0)
    await wait_for(
        lambda: any("SAR MARK waypoint FAILED trk 9" in t.text for t in fake.statustexts),
        3.0,
        "the aborted mark's STATUSTEXT",
    )


@pytest.mark.e2e
async def test_no_upload_when_the_download_failed(hub: TelemetryHub, fake: FakeAutopilot) -> None:
    fake.set_mission(EXISTING)
    fake.fail_mission_download = True
    out = MavlinkOut(hub, enabled(mark="waypoint"))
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
    with FakeAutopilot(
        f"udpout://127.0.0.1:{free_udp_port()}", mission_int=False, scenario=Scenario(arm_at_s=0.0)
    ) as fake:
        async with connected_hub(fake, ready=MARKABLE) as hub:
            out = MavlinkOut(hub, enabled(mark="waypoint"))
            outcome = await out.report_person(*FIX, 0.9, track_id=7)
    assert outcome.mark is not None and not outcome.mark.ok
    assert "INT_MESSAGES_NOT_SUPPORTED" in outcome.mark.detail
    assert fake.uploads == []


@pytest.mark.e2e
async def test_roi_at_the_target_altitude_with_ack_checked_and_cleared_after_the_time(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    """Issue 24: the ROI stayed on the target for the rest of the flight; now it is cleared."""
    out = MavlinkOut(
        hub, enabled(mark="roi", mark_roi_clear_s=0.5, statustext_global_interval_s=0.0)
    )
    marks = asyncio.create_task(out.run_marks(), name="mavlink marks")
    try:
        ok = await out.report_person(*FIX, 0.9, track_id=8, alt_m=-3.5)
        assert ok.mark is not None and ok.mark.ok
        [cmd] = [c for c in fake.commands if c.command == MAV_CMD_DO_SET_ROI_LOCATION]
        assert cmd.kind == "int" and cmd.frame == 3
        assert cmd.params[4:7] == [degE7(FIX[0]), degE7(FIX[1]), -3.5]

        def cleared() -> list[Any]:
            return [c for c in fake.commands if c.command == MAV_CMD_DO_SET_ROI_NONE]

        await wait_for(cleared, 5.0, "the ROI cleared")
        assert cleared()[0].t - cmd.t >= 0.45
        fake.command_results[MAV_CMD_DO_SET_ROI_LOCATION] = 2  # DENIED
        denied = await out.report_person(*FIX, 0.9, track_id=9)
        assert denied.mark is not None and not denied.mark.ok and "DENIED" in denied.mark.detail
        assert math.isfinite(cmd.t)
    finally:
        marks.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await marks


@pytest.mark.e2e
async def test_roi_never_cleared_with_zero(hub: TelemetryHub, fake: FakeAutopilot) -> None:
    out = MavlinkOut(hub, enabled(mark="roi", mark_roi_clear_s=0.0))
    marks = asyncio.create_task(out.run_marks(), name="mavlink marks")
    try:
        ok = await out.report_person(*FIX, 0.9, track_id=8)
        assert ok.mark is not None and ok.mark.ok
        out_later = await out.report_person(FIX[0] + 1e-3, FIX[1], 0.9, track_id=10)
        assert out_later.mark is not None and out_later.mark.ok  # a round trip after the first
    finally:
        marks.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await marks
    assert not [c for c in fake.commands if c.command == MAV_CMD_DO_SET_ROI_NONE]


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
        hub, enabled(mark="waypoint", statustext_interval_s=0.0, statustext_global_interval_s=0.0)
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
        await wait_for(lambda: len(fake.uploads) == 1, 40.0, "the first waypoint")
    finally:
        marks.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await marks
    assert first.sent and second.sent and first.mark is None and took < 2.0, took


@pytest.mark.e2e
async def test_the_global_text_limit_never_holds_up_a_mark(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    """A second target's STATUSTEXT held back by ``statustext_global_interval_s`` (another
    target's just went out) still gets its ROI: the limit is for the ground station's screen."""
    out = MavlinkOut(hub, enabled(mark="roi", statustext_global_interval_s=600.0))
    first = await out.report_person(*FIX, 0.9, track_id=31)
    second = await out.report_person(FIX[0] + 1e-3, FIX[1], 0.9, track_id=32)
    assert first.sent and first.mark is not None and first.mark.ok, first
    assert not second.sent and second.skipped == "rate-limited", second
    assert second.mark is not None and second.mark.ok, second
    rois = [c for c in fake.commands if c.command == MAV_CMD_DO_SET_ROI_LOCATION]
    assert [round(c.params[4]) for c in rois] == [degE7(FIX[0]), degE7(FIX[0] + 1e-3)]
