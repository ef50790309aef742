"""`sard health` — ask the running daemon (127.0.0.1), or check everything here with --standalone.

Exit 0 healthy (degraded counts as healthy, with its reason shown), 3 unhealthy, 2 bad config.
"""

from __future__ import annotations

import argparse
import asyncio

import aiohttp

from sard.cli.args import add_config, config_of, finite
from sard.config import SardConfig
from sard.errors import EXIT_OK, EXIT_UNHEALTHY
from sard.health.report import Check, HealthReport
from sard.output import emit_json, emit_line, emit_table

CHECKS = ("model", "camera", "autopilot", "webhook", "outbox")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser(
        "health", help="health of the daemon, or of this setup", description=__doc__
    )
    add_config(parser, "the daemon's TOML config (default: built-in defaults)")
    parser.add_argument("--standalone", action="store_true",
                        help="run the checks here instead of asking the daemon")  # fmt: skip
    parser.add_argument("--skip", action="append", choices=CHECKS, default=[],
                        help="with --standalone: leave a check out (repeatable)")  # fmt: skip
    parser.add_argument(
        "--timeout", type=finite, default=5.0, help="seconds to wait for the daemon"
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.set_defaults(handler=run)


async def ask_daemon(cfg: SardConfig, timeout_s: float) -> HealthReport:
    url = f"http://{cfg.health.host}:{cfg.health.port}/healthz"
    try:
        async with (
            aiohttp.ClientSession(timeout=aiohttp.ClientTimeout(total=timeout_s)) as http,
            http.get(url) as resp,
        ):
            return HealthReport.from_json(await resp.json())
    except (aiohttp.ClientError, TimeoutError, ValueError, KeyError) as err:
        reason = str(err) or type(err).__name__
        return HealthReport((Check.failed("daemon", f"not reachable at {url}: {reason}"),))


def run(args: argparse.Namespace) -> int:
    cfg = config_of(args)
    if args.standalone:
        from sard.health.standalone import standalone_report

        report = asyncio.run(standalone_report(cfg, skip=frozenset(args.skip)))
    else:
        report = asyncio.run(ask_daemon(cfg, args.timeout))
    if args.json:
        emit_json(report.to_json())
    else:
        emit_table([{"check": c.name, "level": c.level, "reason": c.reason} for c in report.checks])
        emit_line(f"status: {report.status}")
    return EXIT_OK if report.healthy else EXIT_UNHEALTHY
