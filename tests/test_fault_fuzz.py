"""Mutated MAVLink into sard's MAVLink input (MAVSDK behind `TelemetryHub`), on 127.0.0.1.

`sitl.mavfuzz` builds valid frames of every message sard reads and mutates each one (half keep a
valid CRC so that NaN, inf, extreme integers and random bytes reach the decoders). The fake
autopilot streams the real flight meanwhile: the hub must keep a pose (no stall > 3 s), raise
nothing, and still talk to the autopilot afterwards. NaN/inf/out-of-range telemetry values are
also property-tested at the buffer (tests/test_link_buffer.py) and injected by the fake
(tests/test_link_faults.py::test_corrupt_values_are_rejected_counted_and_give_no_pose).
`benchmarks/fuzz_mavlink.py` runs the same with 10⁶ frames.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, MutableMapping
from typing import Any, Literal

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from structlog.testing import capture_logs

from sard.config.link import TelemetryConfig
from sard.telemetry import TelemetryHub
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.mavfuzz import KINDS, fuzz_hub

pytestmark = [pytest.mark.fault, pytest.mark.e2e]


async def test_20k_mutated_frames_raise_nothing_and_never_stall(
    record_property: Callable[[str, object], None],
) -> None:
    figures = await fuzz_hub(20_000, seed=1, rate_hz=5000.0)
    await asyncio.get_running_loop().shutdown_default_executor()
    for key in ("seconds", "longest_without_pose_s", "healthy_after_s", "rejected"):
        record_property(key, figures[key])
    assert set(figures["kinds"]) == set(KINDS), figures
    assert figures["unhandled"] == [], figures
    assert figures["longest_without_pose_s"] < 3.0, figures
    assert figures["healthy_after_s"] is not None, figures
    assert figures["statustext_after"], figures  # the outgoing path still works
    assert sum(figures["rejected"].values()) > 0, figures  # the bad values were seen, and refused


@pytest.mark.parametrize("wire", ["tcp", "serial"])
async def test_mutated_bytes_on_a_tcp_or_serial_stream_raise_nothing_and_never_stall(
    wire: Literal["tcp", "serial"],
) -> None:
    """The same mutations as a byte stream (`sard.telemetry.streamlink`): torn, concatenated
    and junk frames between the autopilot's own; only CRC-valid frames reach MAVSDK."""
    figures = await fuzz_hub(3_000, seed=2, rate_hz=3000.0, wire=wire)
    await asyncio.get_running_loop().shutdown_default_executor()
    assert figures["junk_bytes"] > 10_000, figures  # the mutations arrived, and were dropped
    assert figures["unhandled"] == [], figures
    assert figures["longest_without_pose_s"] < 3.0, figures
    assert figures["healthy_after_s"] is not None, figures
    assert figures["statustext_after"], figures


async def test_non_utf8_statustext_is_logged_not_printed_raw(
    capfd: pytest.CaptureFixture[str],
) -> None:
    """Found by the fuzzer: MAVSDK logs the autopilot's STATUSTEXT; bytes that are not UTF-8
    made mavsdk's log wrapper print "Error in log callback" (a raw line in journald's JSON).

    The line is awaited in structlog's own capture: polling ``capfd`` while MAVSDK's thread
    writes loses lines (its read and truncate race the writer: CI failed on it); the file
    descriptors are read once, after the hub has stopped."""
    port = free_udp_port()
    url = f"udpout://127.0.0.1:{port}"
    with FakeAutopilot(url, profile="ardupilot") as fake, capture_logs() as entries:
        cfg = TelemetryConfig(connect=f"udpin://127.0.0.1:{port}", connect_timeout_s=5.0)
        async with TelemetryHub(cfg) as hub:
            await hub.wait_connected(timeout_s=10.0)
            mav = mav2.MAVLink(None, srcSystem=fake.system_id, srcComponent=1)
            frame = mav.statustext_encode(6, b"bad \xff\xfe\x98 bytes", 0, 0).pack(mav)
            assert fake.send_raw(frame)  # from the autopilot's address: the link's only peer

            def statustext() -> list[MutableMapping[str, Any]]:
                return [
                    e for e in list(entries) if str(e["event"]).startswith("MAVLink: info: bad")
                ]

            await wait_for(statustext, 5.0, "the STATUSTEXT in the structured log")
    await asyncio.get_running_loop().shutdown_default_executor()
    (entry,) = statustext()
    assert entry["event"] == "MAVLink: info: bad \ufffd\ufffd\ufffd bytes", entry
    assert str(entry["source"]).startswith("system_impl.cpp"), entry  # MAVSDK's, via structlog
    printed = capfd.readouterr()
    assert "Error in log callback" not in printed.out + printed.err
    assert "MAVLink: info: bad" not in printed.out + printed.err  # not printed by MAVSDK itself
