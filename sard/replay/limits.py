"""What a telemetry file (DJI .SRT, CSV, JSONL) may hold: the bounds every reader applies.

A file from outside is bounded in size, line length and row count before it is parsed, and
every value must be physically possible: a ``rel_alt`` of 1e308 or a ``dzoom_ratio`` of 1e300
is a bad row (a warning, skipped), not an internal error or a 7× slower replay. The numbers
are generous against real logs: a DJI cue is < 400 bytes, an hour at 60 fps is 216,000 cues
(about 65 MB).
"""

from __future__ import annotations

import math
from pathlib import Path

from sard.errors import InputError

MAX_FILE_BYTES = 64 * 2**20
MAX_LINE_CHARS = 4096
MAX_ROWS = 500_000
"""Cues or rows: 2.3 h at 60 fps, 4.6 h at 30 fps (a drone battery lasts under an hour)."""

RANGES: dict[str, tuple[float, float]] = {
    "t": (-1e6, 1e6),
    "alt": (-1000.0, 20000.0),  # metres, relative or AMSL
    "angle": (-720.0, 720.0),  # degrees: headings, attitude and gimbal angles
    "focal_len": (0.0, 1e5),  # mm (35 mm equivalent included; 0 = not written)
    "dzoom_ratio": (-1e6, 1e6),  # some models write fixed point (20000 = 2×); ≤ 0 = none
}
"""Allowed values per kind of field (`kind_of` maps a field name to its kind)."""


def kind_of(name: str) -> str | None:
    """The `RANGES` kind of a field name from any of the readers, or None (no bound)."""
    if name in RANGES:
        return name
    if "alt" in name:
        return "alt"
    if name.endswith(("heading", "pitch", "roll", "yaw", "_deg")):
        return "angle"
    return None


def out_of_range(name: str, value: float) -> str | None:
    """Why ``value`` is impossible for field ``name``, or None."""
    kind = kind_of(name)
    if kind is None or math.isnan(value):
        return None
    low, high = RANGES[kind]
    return None if low <= value <= high else f"{name} {value:g} outside [{low:g}, {high:g}]"


def check_size(path: Path, what: str = "telemetry") -> None:
    """`InputError` for a file larger than `MAX_FILE_BYTES` (checked before it is read)."""
    try:
        size = path.stat().st_size
    except OSError as err:
        raise InputError(f"{path}: cannot read {what}: {err.strerror}") from err
    if size > MAX_FILE_BYTES:
        raise InputError(
            f"{path}: {size / 2**20:.0f} MiB is larger than a telemetry log can be "
            f"({MAX_FILE_BYTES // 2**20} MiB)"
        )


def check_rows(path: str, rows: int) -> None:
    """`InputError` once a file holds more than `MAX_ROWS` rows or cues."""
    if rows > MAX_ROWS:
        raise InputError(f"{path}: more than {MAX_ROWS:,} telemetry rows (cues)")
