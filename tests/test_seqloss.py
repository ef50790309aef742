"""Packet loss from MAVLink sequence numbers: header parsing and gap counting."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v10 import common as mav1
from pymavlink.dialects.v20 import common as mav2

from sard.service.health import link_quality
from sard.telemetry.seqloss import (
    LATE_WINDOW,
    LossStats,
    SequenceLoss,
    frame_headers,
)
from sard.telemetry.state import LinkState
from sard.telemetry.udplink import LinkCounters


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _v2(seq: int, system: int = 1, component: int = 1, *, signed: bool = False) -> bytes:
    m = mav2.MAVLink(None, srcSystem=system, srcComponent=component)
    if signed:
        m.signing.secret_key = bytes(32)
        m.signing.link_id = 0
        m.signing.sign_outgoing = True
    m.seq = seq
    return bytes(m.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(m))


def _v1(seq: int, system: int = 1, component: int = 1) -> bytes:
    m = mav1.MAVLink(None, srcSystem=system, srcComponent=component)
    m.seq = seq
    return bytes(m.heartbeat_encode(2, 12, 0, 0, 4).pack(m))


def test_headers_of_v1_v2_and_signed_frames_in_one_datagram() -> None:
    data = _v2(7) + _v1(8, 2, 3) + _v2(9, 1, 154, signed=True) + _v2(10)
    assert list(frame_headers(data)) == [(1, 1, 7), (2, 3, 8), (1, 154, 9), (1, 1, 10)]


@pytest.mark.parametrize("cut", [1, 5, 11, 20])
def test_a_truncated_frame_ends_the_datagram(cut: int) -> None:
    whole = _v2(1)
    assert list(frame_headers(whole + whole[:cut])) == [(1, 1, 1)]


def test_junk_yields_nothing() -> None:
    assert list(frame_headers(b"\x00\x01garbage" + _v2(1))) == []
    assert list(frame_headers(b"")) == []


@given(st.lists(st.booleans(), min_size=1, max_size=2000), st.integers(0, 255))
def test_gaps_count_exactly_what_was_lost(kept: list[bool], start: int) -> None:
    """Any loss pattern, across 8-bit wrap-arounds, as long as fewer than 256 - LATE_WINDOW
    go missing in a row (more would read as a late datagram)."""
    if not kept[0] or "F" * (255 - LATE_WINDOW) in "".join("T" if k else "F" for k in kept):
        kept = [True, *kept[: 254 - LATE_WINDOW]]
    clock, loss = Clock(), SequenceLoss(clock=Clock())
    loss._clock = clock
    last_kept = max(i for i, k in enumerate(kept) if k)
    for i, k in enumerate(kept):
        clock.t += 0.01
        if k:
            loss.add(1, 1, (start + i) % 256)
    s = loss.stats()
    assert s.received == sum(kept)
    assert s.lost == sum(1 for k in kept[: last_kept + 1] if not k)


def test_components_are_counted_apart_and_own_messages_ignored() -> None:
    clock = Clock()
    loss = SequenceLoss(clock=clock)
    loss.ignore(7, 191)  # sard on vehicle 7, as the hub sets it once the autopilot is heard
    for seq in (0, 1, 3):  # autopilot: 2 lost
        loss.add(7, 1, seq)
    for seq in (100, 101):  # gimbal, own counter: none lost
        loss.add(7, 154, seq)
    for seq in (0, 50, 200):  # sard's own heartbeats, echoed back by a router
        loss.add(7, 191, seq)
    s = loss.stats()
    assert (s.received, s.lost) == (5, 1)
    assert s.loss == pytest.approx(1 / 6)


def test_silence_resyncs_instead_of_counting_the_outage() -> None:
    clock = Clock()
    loss = SequenceLoss(resync_s=1.0, clock=clock)
    loss.add(1, 1, 10)
    clock.t += 5.0  # link down; the autopilot rebooted and restarted its counter
    loss.add(1, 1, 0)
    clock.t += 0.1
    loss.add(1, 1, 2)
    assert (loss.stats().received, loss.stats().lost) == (3, 1)


def test_window_forgets_old_seconds() -> None:
    clock = Clock()
    loss = SequenceLoss(window_s=10, clock=clock)
    loss.add(1, 1, 0)
    loss.add(1, 1, 5)  # 4 lost, now
    clock.t += 0.5
    loss.add(1, 1, 6)
    assert loss.stats().window_loss == pytest.approx(4 / 7)
    for i in range(7, 27):  # 20 s of loss-free traffic
        clock.t += 1.0
        loss.add(1, 1, i)
    s = loss.stats()
    assert s.window_lost == 0 and s.window_received == 10 and s.lost == 4
    assert SequenceLoss(clock=clock).stats().loss is None


@pytest.mark.parametrize("kw", [{"resync_s": 0.0}, {"resync_s": float("nan")}, {"window_s": 0}])
def test_bad_settings_are_refused(kw: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="resync_s"):
        SequenceLoss(**kw)  # type: ignore[arg-type]


def test_duplicated_and_late_datagrams_are_not_loss() -> None:
    """A relay that duplicates 2 % of datagrams read as 84 % loss (each repeat = 255 lost)."""
    clock = Clock()
    loss = SequenceLoss(clock=clock)
    for seq in (0, 1, 1, 2, 3, 2, 4, 4, 4, 5):  # repeats, and a late 2
        clock.t += 0.01
        loss.add(1, 1, seq)
    s = loss.stats()
    assert (s.received, s.lost, s.duplicates) == (6, 0, 4)
    loss.add(1, 1, 10)  # a real gap after them still counts
    assert loss.stats().lost == 4


def test_a_corrupted_frame_is_not_counted() -> None:
    good = _v2(5)
    for i in (3, 12, len(good) - 1):  # sequence byte, payload, CRC
        bad = bytearray(good)
        bad[i] ^= 0x40
        assert list(frame_headers(bytes(bad))) == []
    unknown = bytearray(_v1(1))
    unknown[5] = 255  # no such message id
    assert list(frame_headers(bytes(unknown))) == []


def _link(loss: LossStats | None, socket: LinkCounters | None = None) -> LinkState:
    return LinkState("udpin://127.0.0.1:14540", True, True, 1, 0.0, {}, None, None, None, None,
                     None, None, None, loss, socket)  # fmt: skip


def test_link_health_reports_the_loss_and_degrades_when_most_is_lost() -> None:
    assert link_quality(_link(None)).level == "ok"
    low = link_quality(_link(LossStats(100, 5, 95, 5)))
    assert (low.level, low.reason) == ("ok", "packet loss 5.0 % over the last 60 s")
    high = link_quality(_link(LossStats(100, 500, 40, 60)))
    assert (high.level, high.reason) == ("degraded", "packet loss 60.0 % over the last 60 s")


def test_link_health_degrades_while_a_second_source_is_refused() -> None:
    quiet = LinkCounters("127.0.0.1:5000", 0, 3, "127.0.0.1:6000", 61.0, 0)
    assert link_quality(_link(LossStats(100, 0, 50, 0), quiet)).level == "ok"
    busy = LinkCounters("127.0.0.1:5000", 0, 40, "127.0.0.1:6000", 0.5, 0)
    check = link_quality(_link(LossStats(100, 0, 50, 0), busy))
    assert check.level == "degraded"
    assert check.reason == (
        "refusing datagrams from a second source (127.0.0.1:6000; 40 so far): "
        "only 127.0.0.1:5000 is accepted"
    )
