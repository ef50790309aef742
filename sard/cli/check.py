"""`sard check [--config] FILE` — validate a config as `sard run` would start it, start nothing.

The path may be given as ``--config FILE``, like every other command, or positionally. First
the file itself (every error with its dotted path), then every start-up validation of
`sard run` (`sard.service.preflight`): the webhook's signing secret, the model resolved and
opened (not run), a file camera source present and readable, the link URL. Each problem is one
line on stderr; an error exits 2, a warning (a device or stream that may appear later) is
printed and the config is still ok (exit 0).
"""

from __future__ import annotations

import argparse

from sard.config import load_config
from sard.errors import EXIT_OK, EXIT_USAGE, ConfigError, UsageError
from sard.output import emit_error, emit_json, emit_line, emit_warning


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser("check", help="validate a config file", description=__doc__)
    parser.add_argument("path", nargs="?", metavar="FILE", help="path of the TOML config")
    parser.add_argument("--config", metavar="FILE", help="the same, as every command spells it")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.set_defaults(handler=run)


def _path(args: argparse.Namespace) -> str:
    given: list[str] = [p for p in (args.path, args.config) if p is not None]
    if not given:
        raise UsageError("sard check: name the config: sard check --config FILE")
    if len(given) == 2 and given[0] != given[1]:
        raise UsageError(f"sard check: two configs given ({given[0]}, {given[1]}): name one")
    return given[0]


def run(args: argparse.Namespace) -> int:
    path = _path(args)
    try:
        config = load_config(path)
    except ConfigError as err:
        return _report(args, err.source, err.errors, [])
    from sard.service.preflight import preflight  # onnxruntime and OpenCV: only once it parsed

    found = preflight(config)
    return _report(args, path, found.errors, found.warnings)


def _report(args: argparse.Namespace, source: str, errors: list[str], warnings: list[str]) -> int:
    if args.json:
        emit_json({"config": source, "ok": not errors, "errors": errors, "warnings": warnings})
    else:
        for line in warnings:
            emit_warning(f"{source}: {line}")
        for line in errors:
            emit_error(f"{source}: {line}")
        if not errors:
            emit_line(f"{source}: ok")
    return EXIT_USAGE if errors else EXIT_OK
