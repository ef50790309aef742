"""`sard run --config FILE` — the daemon (what the systemd unit starts)."""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys

import structlog

from sard.cli.args import add_config, config_of
from sard.errors import EXIT_OK, ConfigError
from sard.logs import configure_logging

log = structlog.get_logger("sard.service")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser("run", help="run the daemon", description=__doc__)
    add_config(parser, "path of the TOML config", required=True)
    parser.set_defaults(handler=run)


def _stop_before_start(signum: int, _frame: object) -> None:
    """SIGTERM/SIGHUP while still importing or loading: nothing is running yet, exit clean."""
    raise SystemExit(EXIT_OK)


def run(args: argparse.Namespace) -> int:
    # Until the event loop installs its own handlers (graceful stop), a stop request during
    # start-up (imports, model load) ends the process with 0 instead of dying on the signal.
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _stop_before_start)
    config = config_of(args)  # a bad config: every error listed, exit 2 (sard.cli.main)
    # The daemon logs to stdout (journald); CLI tools keep stdout for results.
    configure_logging(args.log_level or config.service.log_level, stream=sys.stdout)
    from sard.service.preflight import preflight
    from sard.service.signals import run_until_signalled
    from sard.service.wiring import build_service  # the heavy imports only for `run`

    # What `sard check` checks, before the model loads: the same lines, the same exit 2.
    found = preflight(config)
    for line in found.warnings:
        log.warning("startup_warning", problem=line)
    if found.errors:
        raise ConfigError(args.config, found.errors)

    asyncio.run(run_until_signalled(build_service(config)))
    return EXIT_OK
