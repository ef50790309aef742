"""The error vocabulary of sard, and the CLI exit code each error maps to.

Library code raises these (translated at the boundary with ``raise ... from err``); the CLI
prints ``str(err)`` as one line and exits with ``err.exit_code``. Exit codes are documented in
``docs/cli.md``: 0 ok, 1 runtime failure, 2 usage/config/input error, 3 unhealthy.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_USAGE = 2
EXIT_UNHEALTHY = 3


class SardError(Exception):
    """Base of every error sard reports to a user; its message is one line."""

    exit_code: int = EXIT_RUNTIME


class UsageError(SardError):
    """Bad command line, bad input file, or bad config: the user must change something."""

    exit_code = EXIT_USAGE


class ConfigError(UsageError):
    """The config failed to load or validate; ``errors`` lists every problem as ``path: reason``."""

    def __init__(self, source: str, errors: list[str]) -> None:
        self.source = source
        self.errors = errors
        first = errors[0] if errors else "invalid"
        more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
        super().__init__(f"{source}: {first}{more}")


class InputError(UsageError):
    """An input file (CSV, image, model, telemetry log) is missing or malformed."""


class ModelError(UsageError):
    """A detector model is missing, truncated, has the wrong hash or an unknown head format."""


class RuntimeFailure(SardError):
    """Something failed while running (a peer vanished, a write failed)."""

    exit_code = EXIT_RUNTIME
