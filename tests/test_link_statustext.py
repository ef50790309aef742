"""STATUSTEXT wording (pure) and what arrives at the fake autopilot (real MAVLink over UDP)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from link_support import fake_fixture, hub_fixture
from structlog.testing import capture_logs

from sard.config.link import MavlinkConfig
from sard.errors import InputError
from sard.mavlink import MavlinkOut
from sard.mavlink.statustext import (
    CHUNK,
    MAV_SEVERITY,
    RateLimiter,
    chunks,
    person_text,
    unlocated_text,
)
from sard.telemetry import TelemetryHub
from sitl.autopilot import FakeAutopilot, StatusTextRecord, wait_for


@given(
    lat=st.floats(-90, 90),
    lon=st.floats(-180, 180),
    conf=st.floats(0, 1),
    sigma=st.one_of(st.none(), st.floats(0, 1e4)),
    track=st.one_of(st.none(), st.integers(0, 10**9)),
)
def test_first_chunk_stands_alone(
    lat: float, lon: float, conf: float, sigma: float | None, track: int | None
) -> None:
    text = person_text(lat, lon, conf, sigma_m=sigma, track_id=track)
    first = chunks(text)[0]
    assert len(first) <= CHUNK
    head = first.rstrip(" |").split(" ")
    assert head[0:2] == ["SAR", "PERSON"]
    lat_s, lon_s = head[2].split(",")
    assert abs(float(lat_s) - lat) <= 5e-7 and abs(float(lon_s) - lon) <= 5e-7
    assert head[3] == f"{round(conf * 100)}%"
    if track is not None:
        assert chunks(text)[1].startswith(f"trk {track}")
    assert text.isascii()


def test_example_headline() -> None:
    text = person_text(50.294249, 18.673323, 0.92, sigma_m=3.2, track_id=17)
    assert chunks(text)[0].startswith("SAR PERSON 50.294249,18.673323 92%")
    assert chunks(text)[1] == "trk 17 sigma 3.2m"
    assert person_text(50.294249, 18.673323, 0.92) == "SAR PERSON 50.294249,18.673323 92%"


@pytest.mark.parametrize(
    ("lat", "lon", "conf"), [(91, 0, 0.5), (0, 181, 0.5), (0, 0, 1.5), (float("nan"), 0, 0.5)]
)
def test_bad_fix_is_an_input_error(lat: float, lon: float, conf: float) -> None:
    with pytest.raises(InputError):
        person_text(lat, lon, conf)


def test_a_person_without_a_fix_says_so_in_chunk_1_and_gives_the_drone() -> None:
    text = unlocated_text(
        0.92, drone=(50.294249, 18.673323), track_id=3, alt_m=12.2,
        reason="no pose: gimbal: no sample received",
    )  # fmt: skip
    first, *rest = chunks(text)
    assert first.startswith("SAR PERSON position unknown 92%") and first.endswith("|")
    assert "".join(rest) == (
        "trk 3 drone 50.294249,18.673323 alt 12m no pose: gimbal: no sample received"
    )
    assert "drone position unknown" in unlocated_text(0.5, drone=None)
    with pytest.raises(InputError):
        unlocated_text(1.5, drone=None)


def test_rate_limiter_is_per_key_with_injected_clock() -> None:
    now = [100.0]
    lim = RateLimiter(10.0, clock=lambda: now[0])
    assert lim.allow(1) and not lim.allow(1) and lim.allow(2)
    now[0] += 9.9
    assert not lim.allow(1)
    now[0] += 0.2
    assert lim.allow(1)
    assert lim.suppressed == 2


# --------------------------------------------------------------------------- over MAVLink
fake = fake_fixture()
hub = hub_fixture()


async def _texts(fake: FakeAutopilot, n: int, timeout_s: float = 3.0) -> list[StatusTextRecord]:
    await wait_for(lambda: len(fake.statustexts) >= n, timeout_s, f"{n} STATUSTEXTs")
    return fake.statustexts


@pytest.mark.e2e
async def test_report_arrives_chunked_with_severity(hub: TelemetryHub, fake: FakeAutopilot) -> None:
    cfg = MavlinkConfig(
        severity="critical", statustext_interval_s=10.0, statustext_global_interval_s=0.0
    )
    out = MavlinkOut(hub, cfg)
    outcome = await out.report_person(50.294249, 18.673323, 0.92, sigma_m=3.2, track_id=17)
    assert outcome.sent and outcome.mark is None
    [rec] = await _texts(fake, 1)
    assert rec.severity == MAV_SEVERITY["critical"] == 2
    assert rec.chunks[0].startswith("SAR PERSON 50.294249,18.673323 92%")
    assert len(rec.chunks[0]) == CHUNK and rec.chunks[1:] == ["trk 17 sigma 3.2m"]
    assert rec.text == outcome.text
    # the same track again inside the interval: suppressed; another track: sent
    again = await out.report_person(50.294249, 18.673323, 0.95, track_id=17)
    other = await out.report_person(50.2943, 18.6734, 0.80, track_id=18)
    assert again.skipped == "rate-limited" and not again.sent and other.sent
    texts = await _texts(fake, 2)
    assert len(texts) == 2
    assert texts[1].chunks == ["SAR PERSON 50.294300,18.673400 80%".ljust(49) + "|", "trk 18"]
    assert out.stats.sent == 2 and out.stats.rate_limited == 1


@pytest.mark.e2e
async def test_first_report_warns_updates_notice_and_a_global_limit_spaces_the_tracks(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    """Issue 24 §5: ALERT every 10 s per track buried the autopilot's failsafe texts. A person's
    first report goes out at WARNING, its updates at NOTICE, and however many tracks there are,
    person texts are at least ``statustext_global_interval_s`` apart (a held-back first report
    stays a first report)."""
    now = [0.0]
    cfg = MavlinkConfig(statustext_interval_s=10.0, statustext_global_interval_s=2.0)
    out = MavlinkOut(hub, cfg, clock=lambda: now[0])
    plan = [(0.0, 1, True), (0.5, 2, False), (1.9, 3, False), (2.1, 2, True), (4.2, 1, False),
            (4.3, 3, True), (10.1, 1, True), (10.2, 2, False), (12.2, 2, True)]  # fmt: skip
    for t, track, sent in plan:
        now[0] = t
        outcome = await out.report_person(50.2943 + track / 1e4, 18.6734, 0.8, track_id=track)
        assert outcome.sent == sent, (t, track, outcome)
        assert outcome.skipped == (None if sent else "rate-limited")
    texts = await _texts(fake, 5)
    heard = [(t.text.split("|")[1], t.severity) for t in texts]
    assert heard == [("trk 1", 4), ("trk 2", 4), ("trk 3", 4), ("trk 1", 5), ("trk 2", 5)]
    assert out.stats.rate_limited == 4


@pytest.mark.e2e
async def test_send_text_severities(hub: TelemetryHub, fake: FakeAutopilot) -> None:
    out = MavlinkOut(hub, MavlinkConfig())
    for level in ("emergency", "warning", "info"):
        assert await out.send_text(f"level {level}", level)
    texts = await _texts(fake, 3)
    assert [(t.text, t.severity) for t in texts] == [
        ("level emergency", 0),
        ("level warning", 4),
        ("level info", 6),
    ]
    assert all(t.id == 0 for t in texts)  # a text of one chunk goes without a chunk id
    with pytest.raises(InputError):
        await out.send_text("x", "loud")


@pytest.mark.e2e
@pytest.mark.fault
async def test_a_report_while_the_link_is_down_is_not_sent(
    hub: TelemetryHub, fake: FakeAutopilot
) -> None:
    """Issue 17 item 12: `person_reported` said `sent: true` for 17 s after `link_down` (MAVSDK
    takes the text and sends it into the void); the docs promise ``sent=False``."""
    out = MavlinkOut(hub, MavlinkConfig(statustext_interval_s=0.0))
    fake.pause_heartbeats(8.0)
    await wait_for(lambda: not hub.connected, 5.0, "link down")
    with capture_logs() as logs:
        outcome = await out.report_person(50.2943, 18.6734, 0.8, track_id=31)
    assert not outcome.sent and outcome.skipped is not None
    assert "no autopilot heartbeat" in outcome.skipped
    (line,) = [e for e in logs if e["event"] == "person_reported"]
    assert line["sent"] is False and out.stats.failed == 1
