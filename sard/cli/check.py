"""`sard check CONFIG` — validate a config file and list every error with its dotted path."""

from __future__ import annotations

import argparse

from sard.cli.output import emit_error, emit_json, emit_line
from sard.config import load_config
from sard.errors import EXIT_OK, ConfigError


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser("check", help="validate a config file", description=__doc__)
    parser.add_argument("config", help="path of the TOML config")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    try:
        load_config(args.config)
    except ConfigError as err:
        if args.json:
            emit_json({"config": err.source, "ok": False, "errors": err.errors})
        else:
            for line in err.errors:
                emit_error(f"{err.source}: {line}")
        return err.exit_code
    if args.json:
        emit_json({"config": args.config, "ok": True, "errors": []})
    else:
        emit_line(f"{args.config}: ok")
    return EXIT_OK
