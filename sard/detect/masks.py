"""Image masks: parts of the frame where a detection is never a person (Frigate's habit).

Landing gear, propellers or the payload in view sit at fixed places in the image and can score
as people on every frame. A mask is a polygon in **normalised image coordinates** (x right, y
down, 0..1 across the frame, so one mask fits every resolution of the same camera); a detection
is dropped when its box's bottom centre (the feet: the point the ground fix uses) lies inside
any mask. Pure logic: no I/O.
"""

from __future__ import annotations

from collections.abc import Sequence

Polygon = Sequence[tuple[float, float]]
"""(x, y) vertices, normalised 0..1; closed implicitly."""


def inside(x: float, y: float, polygon: Polygon) -> bool:
    """Even-odd ray casting; a point exactly on an edge may fall either way."""
    hit = False
    n = len(polygon)
    for i in range(n):
        (x1, y1), (x2, y2) = polygon[i], polygon[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            hit = not hit
    return hit


def masked(
    box: tuple[float, float, float, float], width: int, height: int, masks: Sequence[Polygon]
) -> bool:
    """The box's bottom centre (pixels, in a ``width`` × ``height`` frame) lies in a mask."""
    if not masks or width <= 0 or height <= 0:
        return False
    x, y = (box[0] + box[2]) / 2 / width, box[3] / height
    return any(inside(x, y, polygon) for polygon in masks)
