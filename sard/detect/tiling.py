"""SAHI-style slicing, and the ``auto`` decision from the ground sampling distance.

``auto`` assumes a nadir view: the ground sampling distance is
``gsd = 2·alt·tan(hfov/2) / image_width`` (m/px), so a standing 1.7 m person spans
``1.7 / gsd`` source pixels, times the letterbox scale at the model input. When that is below
``min_person_px``, the frame is cut into square tiles of side ``input · person_src / min_px``
(each scaled up to the model input), with the configured overlap, until the person spans enough
or the tile cap is hit. Oblique views see people farther away than the altitude; ``auto``
errs small there, which is why a full-frame pass is kept by default.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

PERSON_HEIGHT_M = 1.7
_GRID = re.compile(r"^([1-9][0-9]?)x([1-9][0-9]?)$")

Box = tuple[int, int, int, int]


@dataclass(frozen=True, slots=True)
class TilePlan:
    """The passes to run on one frame.

    ``tiles`` are source-pixel windows (x0, y0, x1, y1); an empty tuple means one full-frame
    pass. ``reason`` is the decision (``off``, ``grid``, ``auto-one-pass``, ``auto-tiled``,
    ``auto-capped``, ``auto-no-gsd``, ``budget-capped``: `cap_passes`); ``person_px`` the
    estimated person height at model input scale in the finest pass (None without altitude
    and FOV).
    """

    tiles: tuple[Box, ...]
    full_frame: bool
    rows: int
    cols: int
    reason: str
    person_px: float | None = None

    @property
    def passes(self) -> int:
        """Number of ``session.run`` calls for the frame."""
        return len(self.tiles) + (1 if self.full_frame or not self.tiles else 0)

    @property
    def grid(self) -> str:
        return f"{self.rows}x{self.cols}"


def gsd_m_per_px(alt_m: float, hfov_deg: float, width_px: int) -> float:
    """Ground sampling distance of a nadir camera, metres per source pixel."""
    return 2.0 * alt_m * math.tan(math.radians(hfov_deg) / 2.0) / width_px


def _count(length: int, tile: int, overlap: float) -> int:
    if tile >= length:
        return 1
    return math.ceil((length - tile) / (tile * (1.0 - overlap)) - 1e-9) + 1


def _starts(length: int, tile: int, n: int) -> list[int]:
    if n == 1:
        return [0]
    return [round(i * (length - tile) / (n - 1)) for i in range(n)]


def _windows(width: int, height: int, tw: int, th: int, *, rows: int, cols: int) -> tuple[Box, ...]:
    tw, th = min(tw, width), min(th, height)
    return tuple(
        (x, y, x + tw, y + th) for y in _starts(height, th, rows) for x in _starts(width, tw, cols)
    )


def square_tiles(width: int, height: int, side: int, overlap: float) -> tuple[Box, ...]:
    """Square windows of ``side`` source pixels covering the frame, overlapping by at least
    ``overlap`` of a tile, spread evenly edge to edge: the layout `auto_plan` uses in flight,
    and `sard.dataset.slice` for training tiles."""
    tw, th = min(side, width), min(side, height)
    rows, cols = _count(height, th, overlap), _count(width, tw, overlap)
    return _windows(width, height, tw, th, rows=rows, cols=cols)


def grid_plan(
    width: int, height: int, rows: int, cols: int, *, overlap: float, full_frame: bool
) -> TilePlan:
    """An explicit ``RxC`` grid whose tiles overlap by ``overlap`` of a tile."""
    if rows == cols == 1:
        return TilePlan((), True, 1, 1, "grid")
    tw = math.ceil(width / (1 + (cols - 1) * (1 - overlap)))
    th = math.ceil(height / (1 + (rows - 1) * (1 - overlap)))
    return TilePlan(
        _windows(width, height, tw, th, rows=rows, cols=cols), full_frame, rows, cols, "grid"
    )


def auto_plan(
    width: int,
    height: int,
    input_size: int,
    alt_m: float | None,
    hfov_deg: float | None,
    *,
    min_person_px: float,
    max_tiles: int,
    overlap: float,
    full_frame: bool,
) -> TilePlan:
    """Tile only as finely as needed for a person to span ``min_person_px`` at model input."""
    if alt_m is None or hfov_deg is None or alt_m <= 0 or not 0 < hfov_deg < 180:
        return TilePlan((), True, 1, 1, "auto-no-gsd")
    person_src = PERSON_HEIGHT_M / gsd_m_per_px(alt_m, hfov_deg, width)
    whole = person_src * min(input_size / width, input_size / height)
    if whole >= min_person_px:
        return TilePlan((), True, 1, 1, "auto-one-pass", whole)
    side = max(1, math.floor(input_size * person_src / min_person_px))
    reason = "auto-tiled"
    while True:
        tw, th = min(side, width), min(side, height)
        rows, cols = _count(height, th, overlap), _count(width, tw, overlap)
        if rows * cols <= max_tiles:
            break
        reason = "auto-capped"
        side = math.ceil(side * 1.05) + 1
    if rows * cols == 1:
        return TilePlan((), True, 1, 1, reason, whole)
    person = person_src * input_size / max(tw, th)
    tiles = _windows(width, height, tw, th, rows=rows, cols=cols)
    return TilePlan(tiles, full_frame, rows, cols, reason, person)


def cap_passes(
    tp: TilePlan, max_passes: int, width: int, height: int, *, overlap: float
) -> TilePlan:
    """``tp`` with at most ``max_passes`` passes: the grid scaled down evenly (a time budget
    for a detector too slow for the configured plan; `sard.service.daemon`)."""
    if tp.passes <= max_passes:
        return tp
    full = 1 if tp.full_frame else 0
    room = max_passes - full
    if room < 2:
        return TilePlan((), True, 1, 1, "budget-capped")
    k = math.sqrt(room / (tp.rows * tp.cols))
    rows, cols = max(1, math.floor(tp.rows * k)), max(1, math.floor(tp.cols * k))
    while rows * cols > room:  # a side clamped up to 1 leaves the other too large
        if cols >= rows:
            cols -= 1
        else:
            rows -= 1
    if rows * cols == 1:
        return TilePlan((), True, 1, 1, "budget-capped")
    capped = grid_plan(width, height, rows, cols, overlap=overlap, full_frame=tp.full_frame)
    return TilePlan(capped.tiles, capped.full_frame, rows, cols, "budget-capped", tp.person_px)


def plan(
    spec: str,
    width: int,
    height: int,
    input_size: int,
    *,
    alt_m: float | None = None,
    hfov_deg: float | None = None,
    min_person_px: float = 32.0,
    max_tiles: int = 12,
    overlap: float = 0.2,
    full_frame: bool = True,
) -> TilePlan:
    """The tile plan for ``spec`` = ``off`` | ``auto`` | ``RxC``."""
    if spec == "off":
        return TilePlan((), True, 1, 1, "off")
    if spec == "auto":
        return auto_plan(
            width,
            height,
            input_size,
            alt_m,
            hfov_deg,
            min_person_px=min_person_px,
            max_tiles=max_tiles,
            overlap=overlap,
            full_frame=full_frame,
        )
    grid = grid_of(spec)
    if grid is None:
        raise ValueError(f"tiling {spec!r}: expected off, auto or RxC such as 2x3")
    return grid_plan(width, height, *grid, overlap=overlap, full_frame=full_frame)


def grid_of(spec: str) -> tuple[int, int] | None:
    """(rows, cols) of an ``RxC`` tiling; None for ``off``, ``auto`` or anything else."""
    match = _GRID.match(spec)
    return None if match is None else (int(match[1]), int(match[2]))
