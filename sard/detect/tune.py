"""Choosing a model's operating point on validation data: recall first, precision held.

A search-and-rescue detector's costly error is the missed person; a false one costs an
operator a glance, and the tracker's confirmation already drops most single-frame ghosts. So
the point chosen is the one with the highest recall whose precision stays at or above a floor
(`MIN_PRECISION`); where none reaches the floor, the highest F2 (recall weighted four times
precision). Ties go to the cheaper candidate (fewer tile passes, smaller input).

Each (input size, tiling) is run once at `EVAL_CONF`; precision and recall at every threshold
come from the same per-image matches (`sard.detect.bootstrap.at_thresholds`), so a threshold
sweep costs no inference.
The selection is made on a validation split, never on an evaluation set (the CLI refuses a
split named ``eval`` or ``test``), and written to the model's sidecar manifest with `write`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from sard.detect.manifest import Manifest
from sard.detect.tiling import grid_of

MIN_PRECISION = 0.5
"""Below this, more than every other alert-worthy box would be a false one."""

CONFS = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5)
"""Score thresholds swept by default."""


@dataclass(frozen=True, slots=True)
class Candidate:
    """One (size, tiling, threshold) scored on the validation split."""

    size: int
    tiling: str
    conf: float
    precision: float
    recall: float
    f2: float
    map50: float
    ms_per_image: float


def passes(tiling: str) -> int:
    """Detector passes per frame: a grid's tiles plus the full frame, one untiled."""
    grid = grid_of(tiling)
    return 1 if grid is None else grid[0] * grid[1] + 1


def choose(
    cands: Sequence[Candidate], min_precision: float = MIN_PRECISION
) -> tuple[Candidate, str]:
    """The point to fly and why (see the module doc)."""
    if not cands:
        raise ValueError("no candidates")

    def cost(c: Candidate) -> tuple[int, int, float]:
        return (passes(c.tiling), c.size, -c.conf)

    held = [c for c in cands if c.precision >= min_precision]
    if held:
        best = max(held, key=lambda c: (round(c.recall, 6), tuple(-x for x in cost(c))))
        return best, f"highest recall with precision ≥ {min_precision:g}"
    best = max(cands, key=lambda c: (round(c.f2, 6), tuple(-x for x in cost(c))))
    return best, f"no candidate reaches precision {min_precision:g}: highest F2"


def at_edge(chosen: Candidate, confs: Sequence[float]) -> str | None:
    """Why the sweep may have stopped short: the threshold chosen is the lowest one swept
    (recall might still rise below it with precision held), else None."""
    if len(confs) > 1 and chosen.conf == min(confs):
        return (f"the chosen threshold {chosen.conf:g} is the lowest swept: recall may rise "
                "further below it; sweep lower with --confs before trusting the point")  # fmt: skip
    return None


def write(path: Path, manifest: Manifest, chosen: Candidate) -> dict[str, Any]:
    """The model's sidecar JSON at ``path`` with the chosen size, threshold and tiling: an
    existing file keeps its own keys and layout (only ``input_size`` and those two points
    change); otherwise ``manifest`` is written out. Validated before it is written."""
    if path.is_file():
        data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    else:
        data = json.loads(manifest.model_dump_json(exclude_none=True))
    point = dict(data.get("operating_point") or {})
    point.update(conf=chosen.conf, tiling=chosen.tiling)
    data.update(input_size=chosen.size, operating_point=point)
    Manifest.model_validate(data)  # a sidecar sard would then refuse is never written
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    return data


def as_row(c: Candidate) -> dict[str, Any]:
    return {k: round(v, 4) if isinstance(v, float) else v for k, v in asdict(c).items()}
