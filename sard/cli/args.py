"""Argument types shared by the subcommands: one rule for what a number on the command line is."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from sard.config import SardConfig, load_config


def finite(text: str) -> float:
    """A float that is a real number: ``nan``, ``inf`` and ``1e999`` are usage errors (exit 2)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def add_config(parser: argparse.ArgumentParser, help_text: str, *, required: bool = False) -> None:
    """``--config FILE``: the one spelling every subcommand uses for the TOML config."""
    parser.add_argument("--config", required=required, metavar="FILE", help=help_text)


def config_of(args: argparse.Namespace) -> SardConfig:
    """The config named by ``--config``, else the built-in defaults.

    A config that fails to load raises `ConfigError` with every problem; ``sard``'s entry point
    prints each on its own line (exit 2), whichever command read it.
    """
    path: str | Path | None = getattr(args, "config", None)
    return load_config(path) if path is not None else SardConfig()
