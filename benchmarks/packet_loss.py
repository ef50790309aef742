"""Packet loss: the link through a lossy relay (5 % and 20 %, both directions) for minutes.

    nice -n 10 .venv/bin/python benchmarks/packet_loss.py [--minutes 10] [--loss 0.05 0.20]

The fake autopilot flies the lawnmower survey through `sitl.udp_proxy.UdpProxy` to a real
`TelemetryHub`. Per loss level, after a loss-free baseline of ``--baseline`` seconds: every
100 ms the pose 0.1 s ago is asked for and compared with the fake's true pose (position error),
every 2 s a person is reported (STATUSTEXT + ROI), and at the end the true loss (the relay's
counts) is set beside the loss sard exports (`sard.telemetry.seqloss`: sequence-number gaps,
`sard_link_packets_lost_total`). Prints one JSON line per loss level; exits 1 on a crash, a
pose gap > 3 s, a STATUSTEXT that never got through, or an exported loss more than one point
from the truth. Each level ends with a soft reboot
of the autopilot (new source port): the time until sard receives a pose again.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import statistics
import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np
import structlog

from sard.config.link import MavlinkConfig, TelemetryConfig
from sard.mavlink import MavlinkOut
from sard.telemetry import PoseUnavailable, TelemetryHub
from sard.track import GroundPoint, ground_distance_m
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.invariants import check_outgoing
from sitl.scenario import Flight, Scenario
from sitl.udp_proxy import UdpProxy

SURVEY = Scenario(name="survey", arm_at_s=0.0, flight=Flight(pattern="lawnmower"))
ZERO = np.zeros((2, 2))


def _metres(a: Any, b: Any) -> float:
    return ground_distance_m(
        GroundPoint(a.lat_deg, a.lon_deg, ZERO, 0.0), GroundPoint(b.lat_deg, b.lon_deg, ZERO, 0.0)
    )


async def lossy(fraction: float, seconds: float, baseline_s: float, seed: int) -> dict[str, Any]:
    port = free_udp_port()
    with (
        UdpProxy(port, seed=seed) as proxy,
        FakeAutopilot(f"udpout://127.0.0.1:{proxy.port}", scenario=SURVEY, seed=seed) as fake,
    ):
        cfg = TelemetryConfig(connect=f"udpin://127.0.0.1:{port}", connect_timeout_s=5.0)
        async with TelemetryHub(cfg) as hub:
            await hub.wait_connected(timeout_s=15.0)
            await wait_for(lambda: hub.state().healthy, 15.0, "a healthy link")
            await wait_for(lambda: hub.state().loss is not None, 15.0, "the loss count")
            n0, t0 = hub.state().streams["position"].count, time.monotonic()
            await asyncio.sleep(baseline_s)
            base_rate = (hub.state().streams["position"].count - n0) / (time.monotonic() - t0)
            out = MavlinkOut(hub, MavlinkConfig(mark="roi", statustext_interval_s=0.0,
                                                statustext_global_interval_s=0.0,
                                                command_timeout_s=3.0))  # fmt: skip
            proxy.reset_stats()
            loss0 = hub.state().loss
            proxy.drop_fraction = fraction
            n1, t1 = hub.state().streams["position"].count, time.monotonic()
            errors: list[float] = []
            asked = refused = reports = texts_ok = link_down = 0
            longest = 0.0
            last_ok = time.monotonic()
            next_report = time.monotonic()
            track = 0
            while time.monotonic() - t1 < seconds:
                now = time.monotonic()
                asked += 1
                try:
                    pose = hub.pose_at(now - 0.1)
                    errors.append(_metres(pose, fake.true_pose(now - 0.1)))
                    last_ok = now
                except PoseUnavailable:
                    refused += 1
                    longest = max(longest, now - last_ok)
                if now >= next_report:
                    track += 1
                    outcome = await out.report_person(50.2944, 18.6735, 0.9, 3.0, track)
                    reports += 1
                    texts_ok += outcome.sent
                    # not `sent` while the heartbeat is missing (lost in the 20 %): said, honest
                    link_down += not outcome.sent and "LinkDown" in (outcome.skipped or "")
                    next_report = now + 2.0
                await asyncio.sleep(0.1)
            elapsed = time.monotonic() - t1
            rate = (hub.state().streams["position"].count - n1) / elapsed
            proxy.drop_fraction = 0.0
            await asyncio.sleep(0.5)  # the gaps of the last lost messages close
            loss1, up = hub.state().loss, replace(proxy.stats.up)
            healthy_after = await wait_for(lambda: hub.state().healthy, 10.0, "healthy again")
            # then a soft reboot of the autopilot (new source port, stream rates forgotten)
            old_port = fake.source_port
            fake.reboot(downtime_s=1.0)
            await asyncio.sleep(1.0)
            t_boot = time.monotonic()
            await wait_for(lambda: hub.state().healthy, 10.0, "streams after reboot")
            await wait_for(lambda: bool(hub.pose_at(time.monotonic())), 10.0, "pose after reboot",
                           retry_on=(PoseUnavailable,))  # fmt: skip
            reboot_s = time.monotonic() - t_boot
            new_port = fake.source_port != old_port
            running = hub.running
        await asyncio.sleep(1.0)
        received = {s.text.split("|")[0].strip() for s in fake.statustexts}
        bad = check_outgoing(fake)
    errors.sort()
    assert loss0 is not None and loss1 is not None
    lost, got = loss1.lost - loss0.lost, loss1.received - loss0.received
    exported = 100 * lost / max(1, lost + got)
    return {
        "loss_set": fraction,
        "seconds": round(elapsed, 1),
        "true_loss_up_pct": round(100 * up.loss, 2),
        "true_loss_down_pct": round(100 * proxy.stats.down.loss, 2),
        "sard_exported_loss_pct": round(exported, 2),
        "messages_received_lost": [got, lost],
        "rate_based_estimate_pct": round(100 * (1 - rate / base_rate), 2),
        "position_rate_hz": [round(base_rate, 2), round(rate, 2)],
        "pose_available_pct": round(100 * (asked - refused) / asked, 2),
        "longest_without_pose_s": round(longest, 2),
        "pose_error_m": {
            "median": round(statistics.median(errors), 3) if errors else None,
            "p99": round(errors[int(0.99 * (len(errors) - 1))], 3) if errors else None,
            "max": round(errors[-1], 3) if errors else None,
        },
        "reports": reports,
        "statustext_sent_ok": texts_ok,
        "statustext_link_down": link_down,
        "statustext_received": len(received),
        "healthy_after_s": round(healthy_after, 2),
        "reboot_new_port": new_port,
        "receiving_after_reboot_s": round(reboot_s, 2),
        "hub_running": running,
        "bad_mavlink": bad,
        "passed": running
        and longest < 3.0
        and texts_ok + link_down == reports
        and not bad
        and reboot_s <= 5
        and abs(exported - 100 * up.loss) <= 1.0,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--loss", type=float, nargs="+", default=[0.05, 0.20])
    parser.add_argument("--baseline", type=float, default=20.0, help="loss-free seconds first")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR, stream=sys.stderr)
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.ERROR))
    ok = True
    for fraction in args.loss:
        result = asyncio.run(lossy(fraction, args.minutes * 60, args.baseline, args.seed))
        print(json.dumps({"packet_loss": result}), flush=True)
        ok = ok and bool(result["passed"])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
