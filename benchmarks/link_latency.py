"""Link timings against the fake autopilot over UDP on 127.0.0.1 (MAVSDK 4.1 native).

    .venv/bin/python benchmarks/link_latency.py [--rounds N]

Prints, per round: time to connect after the fake's first heartbeat, to a first full pose,
to "link down" after a black-hole starts, and to a healthy link after it ends.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import time

from sard.config.link import TelemetryConfig
from sard.logs import configure_logging
from sard.telemetry import PoseUnavailable, TelemetryHub
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for


async def one_round(blackhole_s: float) -> dict[str, float]:
    port = free_udp_port()
    cfg = TelemetryConfig(connect=f"udpin://127.0.0.1:{port}")
    async with TelemetryHub(cfg) as hub:
        await asyncio.sleep(0.3)  # listening before the autopilot talks, as in the air
        with FakeAutopilot(f"udpout://127.0.0.1:{port}") as fake:
            t0 = time.monotonic()
            await hub.wait_connected(timeout_s=10)
            connect = time.monotonic() - t0
            pose = (
                await wait_for(
                    lambda: hub.pose_at(time.monotonic()), 10, "pose", retry_on=(PoseUnavailable,)
                )
                + connect
            )
            fake.blackhole(blackhole_s)
            down = await wait_for(lambda: not hub.state().connected, 10, "down")
            await asyncio.sleep(max(0.0, blackhole_s - down))
            up = await wait_for(lambda: hub.state().healthy, 10, "up")
    return {
        "connect_s": connect,
        "first_pose_s": pose,
        "down_after_s": down,
        "healthy_after_restore_s": up,
    }


async def main(rounds: int) -> None:
    rows = [await one_round(5.0) for _ in range(rounds)]
    for key in rows[0]:
        values = [r[key] for r in rows]
        print(
            f"{key:26s} median {statistics.median(values):6.3f}  max {max(values):6.3f}  "
            f"(n={rounds})"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, default=3)
    configure_logging("error")
    asyncio.run(main(parser.parse_args().rounds))
