"""The bundled scenarios `sard demo` offers: those that plant someone to find.

`sitl/scenarios/` holds two kinds of file. *Demos* have a `[scene]` with at least one
`[[person]]` searched for (not `crew`): `sard demo` flies, renders and judges them. *Flights*
(`hover`, `orbit`, `lawnmower`) are flight patterns only — what the fake autopilot flies for
the link and SITL tests (`python -m sitl.autopilot --scenario …`); with no one planted a demo on
them could only fail, so `sard demo` does not offer them and refuses them by name.

Read cheaply (TOML only, no validation: `sitl.scene.load_scene` validates what runs), because
`sard demo --help` lists the demos each time the CLI builds its parser.
"""

from __future__ import annotations

import textwrap
import tomllib
from dataclasses import dataclass
from pathlib import Path

SCENARIOS = Path(__file__).with_name("scenarios")


@dataclass(frozen=True, slots=True)
class Entry:
    name: str
    summary: str
    """One line: the file's ``summary`` key, else its first comment line."""
    planted: int
    """People planted to be found (the launch crew not counted)."""


def entry(path: Path) -> Entry:
    """What the catalog says of one scenario file (OSError, TOMLDecodeError if unreadable)."""
    text = path.read_text(encoding="utf-8")
    raw = tomllib.loads(text)
    people = raw.get("person", [])
    planted = sum(1 for p in people if isinstance(p, dict) and not p.get("crew", False))
    summary = raw.get("summary")
    if not isinstance(summary, str) or not summary.strip():
        comments = [ln.lstrip("# ").rstrip() for ln in text.splitlines() if ln.startswith("#")]
        summary = comments[0] if comments else ""
    return Entry(str(raw.get("name", path.stem)), summary.strip(), planted)


def bundled() -> list[Entry]:
    """Every bundled scenario, demos and flights, named by file (what ``--scenario`` takes)."""
    out = []
    for path in sorted(SCENARIOS.glob("*.toml")):
        try:
            found = entry(path)
        except (OSError, tomllib.TOMLDecodeError):
            continue
        out.append(Entry(path.stem, found.summary, found.planted))
    return out


def demos() -> list[Entry]:
    """The bundled scenarios `sard demo` offers: each plants at least one person."""
    return [e for e in bundled() if e.planted > 0]


def demos_help() -> str:
    """``sard demo --help``'s list: one line per demo scenario, and what is not offered."""
    rows = demos()
    width = max((len(e.name) for e in rows), default=0)
    lines = ["scenarios (--scenario NAME):"]
    lines += [f"  {e.name:<{width}}  {e.summary}" for e in rows]
    flights = [e.name for e in bundled() if e.planted == 0]
    if flights:
        note = (
            f"Not demos: {', '.join(flights)} plant no one; they are flight patterns for the "
            "fake autopilot (python -m sitl.autopilot --scenario sitl/scenarios/NAME.toml)."
        )
        lines += ["", *textwrap.wrap(note, 95)]
    return "\n".join(lines)
