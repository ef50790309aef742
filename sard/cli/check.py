"""`sard check [--config] FILE` — validate a config file and list every error with its dotted path.

The path may be given as ``--config FILE``, like every other command, or positionally.
"""

from __future__ import annotations

import argparse

from sard.config import load_config
from sard.errors import EXIT_OK, ConfigError, UsageError
from sard.output import emit_error, emit_json, emit_line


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
        load_config(path)
    except ConfigError as err:
        if args.json:
            emit_json({"config": err.source, "ok": False, "errors": err.errors})
        else:
            for line in err.errors:
                emit_error(f"{err.source}: {line}")
        return err.exit_code
    if args.json:
        emit_json({"config": path, "ok": True, "errors": []})
    else:
        emit_line(f"{path}: ok")
    return EXIT_OK
