"""`sard health` — ask the running daemon (127.0.0.1), or check everything here with --standalone.

Without ``--config`` the daemon's config is the deployed one, /etc/sard/sard.toml (docs/deploy.md),
when it exists, else the built-in defaults. The address asked is the one a running daemon wrote
to ``health.addr`` in that config's state directory (the port it really bound), else the
config's ``[health]`` port.
Exit 0 healthy (degraded counts as healthy, with its reason shown), 3 unhealthy, 2 bad config.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

import aiohttp

from sard.alerts.state import resolve_state_dir
from sard.cli.args import add_config, finite
from sard.config import SardConfig, load_config
from sard.errors import EXIT_OK, EXIT_UNHEALTHY
from sard.health.addr import addr_path, read_addr
from sard.health.report import Check, HealthReport
from sard.logs import configure_logging
from sard.output import emit_json, emit_line, emit_progress, emit_table

CHECKS = ("model", "camera", "autopilot", "webhook", "outbox")
DEFAULT_CONFIG = Path("/etc/sard/sard.toml")
"""Where the systemd unit's daemon reads its config (`systemd/sard.service`, docs/deploy.md)."""
UNIT_STATE_DIR = Path("/var/lib/sard")
"""The unit's ``StateDirectory=sard`` (its ``$STATE_DIRECTORY``; private: readable by root)."""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser(
        "health", help="health of the daemon, or of this setup", description=__doc__
    )
    add_config(parser, f"the daemon's TOML config (default: {DEFAULT_CONFIG} if it exists, else "
               "built-in defaults)")  # fmt: skip
    parser.add_argument("--standalone", action="store_true",
                        help="run the checks here instead of asking the daemon")  # fmt: skip
    parser.add_argument("--skip", action="append", choices=CHECKS, default=[],
                        help="with --standalone: leave a check out (repeatable)")  # fmt: skip
    parser.add_argument(
        "--timeout", type=finite, default=5.0, help="seconds to wait for the daemon"
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.set_defaults(handler=run)


def config_of(args: argparse.Namespace) -> tuple[SardConfig, str]:
    """The daemon's config and where it came from: ``--config``, else `DEFAULT_CONFIG` if it
    exists, else the built-in defaults."""
    if args.config is not None:
        return load_config(args.config), args.config
    if DEFAULT_CONFIG.is_file():
        return load_config(DEFAULT_CONFIG), str(DEFAULT_CONFIG)
    return SardConfig(), "the built-in defaults"


def daemon_address(cfg: SardConfig, source: str) -> tuple[str, int, str]:
    """``(host, port, where it came from)``: the running daemon's ``health.addr`` in its state
    directory when there is one (the config's, else the unit's `UNIT_STATE_DIR`), else the
    config's ``[health]``."""
    states = [resolve_state_dir(cfg.service.state_dir)]
    if cfg.service.state_dir is None:
        states.append(UNIT_STATE_DIR)
    for state in states:
        found = read_addr(state)
        if found is not None:
            return found[0], found[1], str(addr_path(state))
    return cfg.health.host, cfg.health.port, source


async def ask_daemon(host: str, port: int, timeout_s: float, source: str = "") -> HealthReport:
    where = f"{host}:{port}"
    url = f"http://{where}/healthz"
    port_from = f" (port from {source}; --config FILE names another)" if source else ""
    try:
        async with (
            aiohttp.ClientSession(timeout=aiohttp.ClientTimeout(total=timeout_s)) as http,
            http.get(url) as resp,
        ):
            return HealthReport.from_json(await resp.json())
    except TimeoutError:
        reason = f"no answer from {where} within {timeout_s:g} s{port_from}"
    except aiohttp.ClientConnectionError:
        reason = f"no daemon answering on {where}{port_from}"
    except (aiohttp.ClientError, ValueError, KeyError) as err:
        why = type(err).__name__ if isinstance(err, KeyError) else str(err) or type(err).__name__
        reason = f"{where} answered, but not with sard's health report ({why}){port_from}"
    return HealthReport((Check.failed("daemon", reason),))


def run(args: argparse.Namespace) -> int:
    cfg, source = config_of(args)
    if args.standalone:
        report = _standalone(args, cfg)
    else:
        host, port, source = daemon_address(cfg, source)
        report = asyncio.run(ask_daemon(host, port, args.timeout, source))
    if args.json:
        emit_json(report.to_json())
    else:
        emit_table([{"check": c.name, "level": c.level, "reason": c.reason} for c in report.checks])
        emit_line(f"status: {report.status}")
    return EXIT_OK if report.healthy else EXIT_UNHEALTHY


def _standalone(args: argparse.Namespace, cfg: SardConfig) -> HealthReport:
    """The checks here, each announced on stderr as it runs (they take up to ~25 s in all); the
    components' own log lines stay off the terminal (what they say, the table says) unless
    ``--log-level`` asks for them."""
    from sard.health.standalone import standalone_report
    from sard.service.preflight import preflight

    configure_logging(args.log_level or "error", stream=sys.stderr)
    started: dict[str, float] = {}

    def progress(name: str, check: Check | None) -> None:
        if check is None:
            started[name] = time.monotonic()
            emit_progress(f"sard: checking {name} …", end=" ")
        else:
            emit_progress(f"{check.level} ({time.monotonic() - started[name]:.1f} s)")

    progress("config", None)
    found = preflight(cfg)  # what `sard run` refuses to start with: the secret, the model…
    if found.errors:
        config = Check.failed("config", "; ".join(found.errors))
    elif found.warnings:
        config = Check.degraded("config", "; ".join(found.warnings))
    else:
        config = Check.ok("config")
    return asyncio.run(
        standalone_report(cfg, skip=frozenset(args.skip), config=config, progress=progress)
    )
