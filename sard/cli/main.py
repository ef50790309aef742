"""`sard` entry point: parse arguments, dispatch to a subcommand, map errors to exit codes.

Each subcommand lives in ``sard/cli/<name>.py`` and exposes ``register(subparsers)``, which adds
its parser and sets ``handler`` (a callable taking the parsed namespace and returning an exit
code). Any `SardError` becomes one line on stderr and its exit code; anything else is an
internal error (exit 1), with the traceback only under ``--debug``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any, Protocol, cast

import structlog

from sard import __version__
from sard.errors import EXIT_RUNTIME, EXIT_USAGE, ConfigError, SardError
from sard.logs import configure_logging
from sard.output import emit_error

COMMANDS: dict[str, str] = {
    "run": "run the daemon",
    "check": "validate a config file",
    "health": "health of the daemon, or of this setup",
    "geolocate": "geolocate pixels from a CSV of poses (see docs/geolocation.md)",
    "calibrate": "fit camera biases to fixes of a known target",
    "detect": "detect people in images",
    "eval": "score the detector on a labelled dataset",
    "bench": "time the detector",
    "replay": "replay a recorded flight (video + DJI .SRT or log)",
    "demo": "run the whole system against a SITL scenario",
    "model": "inspect, install and quantize detector models",
    "link": "probe the autopilot link, send a STATUSTEXT",
    "dataset": "convert, split and inspect labelled datasets",
    "session": "list the daemon's sessions, export one as GPX, KML or GeoJSON",
    "fleet": "merge several drones' persons from MQTT; serve a map",
}
"""Subcommands in `--help` order with their one-line help (a test checks each module agrees).

Only the module of the command being run is imported: the stages pull in onnxruntime, onnx,
MAVSDK and OpenCV, and `sard check` or `sard --help` should not wait for all of them.
"""

Handler = Callable[[argparse.Namespace], int]

EXIT_BROKEN_PIPE = 141
"""128 + SIGPIPE: what a shell tool returns when its output pipe closes early."""


class _Registrar(Protocol):
    def register(self, sub: argparse._SubParsersAction[Any]) -> None: ...


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        emit_error(f"{self.prog}: {message}")
        raise SystemExit(EXIT_USAGE)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The `sard` parser; with ``only``, just that subcommand's module is imported (the others
    are listed by name and help). ``only=None`` imports and registers every subcommand."""
    parser = _Parser(prog="sard", description="Search-and-rescue daemon for drones.")
    parser.add_argument("--version", action="version", version=f"sard {__version__}")
    parser.add_argument(
        "--log-level",
        choices=("debug", "info", "warning", "error"),
        default=None,
        help="log level (default: the config's, else info)",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, help_text in COMMANDS.items():
        if only is not None and name != only:
            sub.add_parser(name, help=help_text, add_help=False)
            continue
        module = cast(_Registrar, importlib.import_module(f"sard.cli.{name}"))
        module.register(sub)
    return parser


def _command_in(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv`` (the first argument that is not a global option)."""
    args = iter(argv)
    for arg in args:
        if arg == "--log-level":
            next(args, None)
        elif not arg.startswith("-"):
            return arg if arg in COMMANDS else None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI and return its exit code (see docs/cli.md)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(only=_command_in(argv) or "")
    args = parser.parse_args(argv)
    configure_logging(args.log_level or "warning", stream=sys.stderr)
    handler: Handler | None = getattr(args, "handler", None)
    if handler is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return handler(args)
    except SardError as err:
        if args.debug:
            structlog.get_logger("sard.cli").exception("command_failed")
        _report(err)
        return err.exit_code
    except KeyboardInterrupt:
        emit_error("interrupted")
        return 130
    except BrokenPipeError:
        # The reader went away (`sard geolocate … | head`): stop quietly, like a shell tool.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_BROKEN_PIPE
    except Exception as err:
        if args.debug:
            structlog.get_logger("sard.cli").exception("internal_error")
        emit_error(f"internal error: {type(err).__name__}: {err} (run with --debug for details)")
        return EXIT_RUNTIME


def _report(err: SardError) -> None:
    """One line per problem: a bad config lists every error with its path, whichever command
    read it, so a user fixes them all at once (``sard check`` prints the same lines)."""
    if isinstance(err, ConfigError) and err.errors:
        for line in err.errors:
            emit_error(f"{err.source}: {line}")
    else:
        emit_error(str(err))
