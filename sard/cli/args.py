"""Argument types shared by the subcommands: one rule for what a number on the command line is."""

from __future__ import annotations

import argparse
import math


def finite(text: str) -> float:
    """A float that is a real number: ``nan``, ``inf`` and ``1e999`` are usage errors (exit 2)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value
