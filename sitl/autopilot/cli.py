"""``python -m sitl.autopilot``: fly the fake autopilot from a shell until SIGINT/SIGTERM or
``--duration``, optionally writing what it received as JSON (``--record``) at exit.

A separate process is how a second program (``sard link send-text``, MAVProxy) meets the fake
as it would a real vehicle; the tests start it this way too.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path

import structlog

import sitl.autopilot
from sitl.autopilot.fake import FakeAutopilot
from sitl.autopilot.profiles import PROFILES, check_profile
from sitl.scenario import Scenario, load_scenario

PROG = "python -m sitl.autopilot"
log = structlog.get_logger("sitl.autopilot")


def main(argv: list[str] | None = None) -> int:
    """Exit 0 after a clean stop, 2 for a bad ``--connect`` or ``--scenario``."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description=sitl.autopilot.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--connect",
        default="udpout://127.0.0.1:14540",
        help="udpout://HOST:PORT (send to sard's udpin), udpin://HOST:PORT, tcpin://HOST:PORT "
        "(listen, as SITL's 5760; port 0: any), tcpout://HOST:PORT or pty://PATH (a serial "
        "line: PATH links to the pseudo-terminal sard opens as serial://PATH:BAUD)",
    )
    parser.add_argument("--scenario", type=Path, help="scenario TOML (default: hover at 30 m)")
    parser.add_argument("--record", type=Path, help="write what was received as JSON at exit")
    parser.add_argument("--duration", type=float, default=0.0, help="stop after S s (0: never)")
    parser.add_argument("--drop", type=float, default=0.0, help="fraction of packets to drop")
    parser.add_argument("--delay", type=float, default=0.0, help="hold each message S s back")
    parser.add_argument(
        "--jitter", type=float, default=0.0, help="and up to S s more, drawn per message"
    )
    parser.add_argument(
        "--system-id", "--sysid", type=int, default=1, help="the vehicle's MAVLink system id"
    )
    parser.add_argument(
        "--profile",
        choices=PROFILES,
        default="lab",
        help="lab: stream everything from boot; ardupilot: nothing until asked (SRn_* = 0); "
        "px4-onboard: PX4's fast onboard set, never slowed",
    )
    args = parser.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario) if args.scenario else Scenario()
        fake = FakeAutopilot(
            args.connect,
            scenario=scenario,
            system_id=args.system_id,
            profile=check_profile(args.profile, scenario.autopilot),
        )
    except ValueError as err:
        sys.stderr.write(f"{PROG}: error: {err}\n")
        return 2
    fake.drop_fraction = args.drop
    fake.link_delay_s, fake.link_jitter_s = max(0.0, args.delay), max(0.0, args.jitter)
    done = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda *_: done.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        fake.start()
        log.info(
            "fake_autopilot_flying",
            scenario=scenario.name,
            autopilot=scenario.autopilot,
            profile=fake.profile,
            to=f"{fake.host}:{fake.port}",
        )
        done.wait(args.duration if args.duration > 0 else None)
    finally:
        fake.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if args.record:
        args.record.write_text(json.dumps(fake.record(), indent=1), encoding="utf-8")
    return 0
