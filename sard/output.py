"""The output layer of the command-line tools: the one place that writes to stdout/stderr.

Results go to stdout (one JSON object or line per result with ``--json``, else a table);
errors go to stderr as one line ``sard: error: <reason>``, warnings as
``sard: warning: <reason>``.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, TextIO


def emit_json(obj: Any, *, stream: TextIO | None = None) -> None:
    """Write ``obj`` as one JSON line (NaN is written as null, never as a bare NaN)."""
    print(json.dumps(_finite(obj), separators=(", ", ": "), default=str), file=stream or sys.stdout)


def emit_line(text: str = "", *, stream: TextIO | None = None) -> None:
    """Write one line of human-readable text."""
    print(text, file=stream or sys.stdout)


def emit_text(text: str) -> None:
    """Write a document as it is (a map file to stdout), without adding a newline."""
    sys.stdout.write(text)
    sys.stdout.flush()


def emit_error(reason: str) -> None:
    """Write a one-line error to stderr."""
    print(f"sard: error: {reason}", file=sys.stderr)


def emit_warning(reason: str) -> None:
    """Write a one-line warning to stderr (something to fix that does not stop the command)."""
    print(f"sard: warning: {reason}", file=sys.stderr)


def emit_progress(text: str, *, end: str = "\n") -> None:
    """Write progress to stderr at once (``end=" "`` leaves the line open for its outcome)."""
    print(text, end=end, file=sys.stderr, flush=True)


COORDINATE_COLUMNS = frozenset({"lat", "lon", "lat_deg", "lon_deg"})
"""Columns printed to 7 decimals (~1 cm): at 3 (~100 m) a fix is useless to a search team."""


def emit_table(
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[str] | None = None,
    *,
    stream: TextIO | None = None,
) -> None:
    """Write ``rows`` as an aligned plain-text table (floats to 3 decimals; latitude and
    longitude columns, `COORDINATE_COLUMNS`, to 7)."""
    if not rows:
        emit_line("(no rows)", stream=stream)
        return
    cols = list(columns or rows[0].keys())
    places = [7 if c in COORDINATE_COLUMNS else 3 for c in cols]
    cells = [[_cell(row.get(c), n) for c, n in zip(cols, places, strict=True)] for row in rows]
    widths = [max(len(c), *(len(r[i]) for r in cells)) for i, c in enumerate(cols)]
    emit_line("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)), stream=stream)
    emit_line("  ".join("-" * w for w in widths), stream=stream)
    for r in cells:
        emit_line("  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)), stream=stream)


def _cell(value: Any, places: int) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{places}f}"
    return str(value)


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, Iterable) and not isinstance(obj, (str, bytes)):
        return [_finite(v) for v in obj]
    return obj
