"""Fuzz: 10⁶ mutated MAVLink frames into sard's MAVLink input while the real link runs.

    nice -n 10 .venv/bin/python benchmarks/fuzz_mavlink.py [--frames 1000000] [--rate 5000]
    nice -n 10 .venv/bin/python benchmarks/fuzz_mavlink.py --frames 2000 --runs 400

``--runs N``: N short runs in one process, seeds ``--seed`` on, each a start and a stop of the
hub under fuzz (MAVSDK made and destroyed N times: how the teardown abort of docs/reliability.md
was reproduced). Prints one JSON line per run, and exits at the first that fails.

`sitl.mavfuzz.fuzz_hub`: the fake autopilot streams the survey flight to a real `TelemetryHub`
(MAVSDK 4) while mutated datagrams (`sitl.mavfuzz.KINDS`; about half with a valid CRC so that
NaN/inf/extreme values reach the decoders) hit the same UDP port from the autopilot's ids.
A native crash ends this process (the exit status says so). Prints the figures as JSON; exits 1
on an unhandled exception, a stall > 3 s without a pose, or a dead link afterwards.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from typing import Any, Literal

import structlog

from sitl.mavfuzz import fuzz_hub

Wire = Literal["udp", "tcp", "serial"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--rate", type=float, default=5000.0, help="datagrams per second")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--runs", type=int, default=1, help="short runs in one process")
    parser.add_argument(
        "--wire", choices=("udp", "tcp", "serial"), default="udp", help="serial: a pty"
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR, stream=sys.stderr)
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.CRITICAL))
    for seed in range(args.seed, args.seed + args.runs):
        if not run(args.frames, seed, args.rate, args.wire):
            return 1
    return 0


async def _fuzz(frames: int, seed: int, rate: float, wire: Wire) -> dict[str, Any]:
    figures = await fuzz_hub(frames, seed=seed, rate_hz=rate, wire=wire)
    await asyncio.get_running_loop().shutdown_default_executor()
    return figures


def run(frames: int, seed: int, rate: float, wire: Wire = "udp") -> bool:
    figures = asyncio.run(_fuzz(frames, seed, rate, wire))
    figures["passed"] = bool(
        not figures["unhandled"]
        and figures["longest_without_pose_s"] < 3.0
        and figures["healthy_after_s"] is not None
        and figures["statustext_after"]
    )
    figures["frames_per_s"] = round(frames / figures["seconds"], 1)
    print(json.dumps({"fuzz_mavlink": figures}), flush=True)
    return bool(figures["passed"])


if __name__ == "__main__":
    sys.exit(main())
