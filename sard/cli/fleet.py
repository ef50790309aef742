"""`sard fleet` — the ground station's list of persons from several drones, over MQTT.

Subscribes to ``sard/+/person`` and ``sard/+/status`` on the broker (the ``[mqtt]`` section of
``--config``, or ``--broker``), merges the drones' tracks (two drones' fixes within their
combined uncertainty are one person: docs/integrations.md) and serves the list as JSON at
``/persons`` and as a map page at ``/`` (no tiles: no internet needed), updating every second.
Listens on 127.0.0.1 unless ``--host`` says otherwise. Runs until SIGINT/SIGTERM (exit 0).
"""

from __future__ import annotations

import argparse
import asyncio
import signal

from sard.cli.args import add_config, config_of, finite
from sard.config import read_secret
from sard.errors import EXIT_OK, RuntimeFailure, UsageError
from sard.fleet.merge import DEFAULT_GATE
from sard.fleet.service import serving, subscribe
from sard.fleet.state import FleetState
from sard.output import emit_line


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser(
        "fleet", help="merge several drones' persons from MQTT; serve a map", description=__doc__
    )
    add_config(parser, "a TOML config whose [mqtt] section names the broker (default: "
               "127.0.0.1:1883)")  # fmt: skip
    parser.add_argument("--broker", metavar="HOST", help="the broker's host (overrides --config)")
    parser.add_argument("--broker-port", metavar="PORT", type=int,
                        help="the broker's port (overrides --config)")  # fmt: skip
    parser.add_argument("--host", default="127.0.0.1",
                        help="address of the page and /persons (default 127.0.0.1)")  # fmt: skip
    parser.add_argument("--port", type=int, default=8790,
                        help="TCP port of the web page (default 8790; 0 = any free)")  # fmt: skip
    parser.add_argument("--gate", type=finite, default=DEFAULT_GATE,
                        help="merge two drones' fixes within GATE × their combined 1-σ "
                        f"(default {DEFAULT_GATE:g})")  # fmt: skip
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    if not 0 < args.gate <= 100:
        raise UsageError(f"--gate must be in (0, 100], got {args.gate:g}")
    if not 0 <= args.port <= 65535 or (args.broker_port is not None
                                       and not 1 <= args.broker_port <= 65535):  # fmt: skip
        raise UsageError("a port must be in 0–65535 (the broker's in 1–65535)")
    mqtt = config_of(args).mqtt
    changes: dict[str, object] = {
        k: v for k, v in (("host", args.broker), ("port", args.broker_port)) if v
    }
    # never the drone's client id: the broker would drop one of the two connections
    mqtt = mqtt.model_copy(update={**changes, "client_id": None})
    state = FleetState(gate=args.gate)
    password = read_secret("mqtt_password")

    async def main() -> None:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            async with serving(state, args.host, args.port) as port:
                emit_line(f"sard fleet: http://{args.host}:{port}/ (persons at /persons), "
                          f"broker {mqtt.host}:{mqtt.port}")  # fmt: skip
                feed = asyncio.create_task(subscribe(mqtt, state, password=password))
                stopping = asyncio.create_task(stop.wait())
                await asyncio.wait({feed, stopping}, return_when=asyncio.FIRST_COMPLETED)
                stopping.cancel()
                if feed.done():
                    feed.result()  # it ended on its own: its error
                await _cancelled(feed)
        except OSError as err:
            raise RuntimeFailure(f"cannot listen on {args.host}:{args.port}: {err}") from err

    asyncio.run(main())  # SIGINT/SIGTERM: a clean stop, exit 0
    return EXIT_OK


async def _cancelled(task: asyncio.Task[None], within_s: float = 5.0) -> None:
    """Cancel ``task`` until it ends (a library may swallow one cancellation: Python 3.11's
    `asyncio.wait_for` drops it when its future completes at the same moment), bounded."""
    deadline = asyncio.get_running_loop().time() + within_s
    while not task.done() and asyncio.get_running_loop().time() < deadline:
        task.cancel()
        await asyncio.wait({task}, timeout=0.5)
    if not task.done():
        raise RuntimeFailure(f"the broker subscription did not stop within {within_s:g} s")
