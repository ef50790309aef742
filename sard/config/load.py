"""Reading a TOML config file into a validated `SardConfig`, with every error listed by path."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from sard.config.model import SardConfig
from sard.errors import ConfigError

MAX_CONFIG_BYTES = 1024 * 1024
"""A config is a few kB; anything over 1 MiB is a mistake (or an attack), not a config."""

REMOVED_KEYS = {
    "detect.workers": "removed: the daemon detects one frame at a time on one thread (the "
    "camera keeps only its newest frame), so more workers never ran; `detect.threads` gives "
    "the detector more cores (docs/detection.md)",
}
"""Keys that once existed, by dotted path, with why they went: clearer than "unknown key"."""


def load_config(path: str | Path) -> SardConfig:
    """Read and validate ``path``; raise `ConfigError` naming every problem."""
    source = str(path)
    data = _read_toml(Path(path), source)
    return parse_config(data, source)


def parse_config(data: Mapping[str, Any], source: str = "config") -> SardConfig:
    """Validate an already-parsed mapping (e.g. a TOML table) into a `SardConfig`."""
    try:
        return SardConfig.model_validate(dict(data))
    except ValidationError as err:
        raise ConfigError(source, format_validation_errors(err)) from err


def _read_toml(path: Path, source: str) -> dict[str, Any]:
    try:
        size = path.stat().st_size
        if path.is_dir():
            raise ConfigError(source, ["is a directory, not a config file"])
        if size > MAX_CONFIG_BYTES:
            raise ConfigError(
                source,
                [f"file too large ({size / 1e6:.1f} MB > {MAX_CONFIG_BYTES / 1e6:.1f} MB limit)"],
            )
        raw = path.read_bytes()
    except FileNotFoundError as err:
        raise ConfigError(source, ["no such file"]) from err
    except PermissionError as err:
        raise ConfigError(source, ["permission denied"]) from err
    except OSError as err:
        raise ConfigError(source, [f"cannot read: {err.strerror or err}"]) from err
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(source, [f"not UTF-8 text (invalid byte at offset {err.start})"]) from err
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(source, [f"invalid TOML: {err}"]) from err


def format_validation_errors(err: ValidationError) -> list[str]:
    """Turn pydantic's errors into ``dotted.path: reason`` lines a user can act on."""
    lines = []
    for e in err.errors(include_url=False):
        path = _dotted(e["loc"])
        removed = REMOVED_KEYS.get(path) if e["type"] == "extra_forbidden" else None
        lines.append(f"{path}: {removed or _reason(e)}")
    return lines


def _dotted(loc: Sequence[int | str]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else part
    return out or "(top level)"


def _reason(error: Any) -> str:
    kind: str = error["type"]
    ctx: dict[str, Any] = error.get("ctx") or {}
    bounds = {
        "greater_than": ">",
        "greater_than_equal": ">=",
        "less_than": "<",
        "less_than_equal": "<=",
    }
    if kind in bounds:
        limit = next(iter(ctx.values()), "?")
        if isinstance(limit, float) and limit.is_integer():
            limit = int(limit)
        return f"must be {bounds[kind]} {limit} (got {error.get('input')!r})"
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "finite_number":
        return "must be a finite number (NaN and inf are not allowed)"
    if kind == "missing":
        return "required"
    if kind == "value_error":
        return str(ctx.get("error", error["msg"]))
    msg: str = error["msg"]
    if not msg[1:2].isupper():  # keep acronyms such as "URL" intact
        msg = msg[:1].lower() + msg[1:]
    if kind.endswith("_type") or kind.endswith("_parsing"):
        return f"{msg} (got {error.get('input')!r})"
    return msg
