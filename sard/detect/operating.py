"""The operating point in force: a flag, then the user's `[detect]`, then the model's manifest,
then the built-in default — decided here, in one place, for every command and the daemon.

A model is tuned and measured at one point (`Manifest.operating_point`, with `input_size`):
`sard eval` with no options should measure what flies, and the daemon should fly it. A key the
user set (``--conf``, ``detect.conf`` in the TOML: pydantic's ``model_fields_set``) wins; a key
nobody set takes the manifest's value, else `DetectConfig`'s default. `InForce` says which
source gave each value (the ``detector_loaded`` log line, `sard detect`'s first line, `sard
eval`'s record).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Any, Literal

from sard.config.detect import POINT_KEYS, DetectConfig
from sard.detect.manifest import Manifest

Source = Literal["cli", "config", "manifest", "default"]


@dataclass(frozen=True, slots=True)
class InForce:
    """The operating point a detector runs at and where each value came from."""

    values: Mapping[str, Any]
    sources: Mapping[str, Source]

    def describe(self) -> str:
        """One line: ``input_size 960 (manifest), conf 0.25 (config), …``."""
        return ", ".join(f"{k} {_text(v)} ({self.sources[k]})" for k, v in self.values.items())

    def as_dict(self) -> dict[str, dict[str, Any]]:
        """``{key: {"value": …, "source": …}}`` for JSON output."""
        return {k: {"value": v, "source": self.sources[k]} for k, v in self.values.items()}


def _text(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def given_sources(
    cfg: DetectConfig, cli: Collection[str] = (), given: Collection[str] | None = None
) -> dict[str, Source]:
    """The keys the user set and by what: ``cli`` for those in ``cli`` (the flags given), else
    ``config`` for every key of ``given`` (default: ``cfg.model_fields_set``, the keys the
    TOML or a caller named)."""
    keys = set(cfg.model_fields_set if given is None else given) | set(cli)
    return {k: "cli" if k in cli else "config" for k in keys}


def resolve(
    current: Mapping[str, Any], manifest: Manifest, given: Mapping[str, Source], input_size: int
) -> tuple[dict[str, Any], InForce]:
    """The manifest's operating point for every key not in ``given`` (the values to replace in
    ``current``, the settings so far), and the point in force (``input_size``: the size the
    session runs at, known once it is open; the manifest's unless given)."""
    point = manifest.operating_point.model_dump(exclude_none=True)
    filled = {k: v for k, v in point.items() if k not in given}
    sources: dict[str, Source] = {}
    for key in POINT_KEYS:
        if key in given:
            sources[key] = given[key]
        elif key in filled or key == "input_size":
            sources[key] = "manifest"
        else:
            sources[key] = "default"
    values = {k: input_size if k == "input_size" else filled.get(k, current[k]) for k in POINT_KEYS}
    return filled, InForce(values, sources)
