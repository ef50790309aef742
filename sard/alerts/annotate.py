"""The annotated JPEG a rescuer sees first: boxes, track ids, the fix, its 1-σ circle, a scale bar,
the time, the altitude and a north arrow.

Pure OpenCV on a copy of the frame (BGR, uint8, H×W×3 or H×W). The ground sample distance
``gsd_m`` (metres per pixel at the target) turns ``sigma_m`` into a circle radius and gives the
scale bar; without it neither is drawn. An oblique frame has no single scale, so both are drawn
*at the person*: the circle around the feet (the box's bottom-centre, the ground point the fix
locates: `sard.geo.engine.box_anchor`), the bar just under them. The target's label shows the
alert's ``confidence`` (the payload's number), not the frame's box score.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

TARGET = (0, 0, 255)  # red, BGR
OTHER = (0, 200, 255)  # amber
WHITE = (255, 255, 255)
BLACK = (0, 0, 0)


@dataclass(frozen=True, slots=True)
class Box:
    """A detection in frame pixels (x right, y down), with its tracker id when it has one."""

    x1: float
    y1: float
    x2: float
    y2: float
    score: float
    track_id: int | None = None


def nice_length_m(max_m: float) -> float:
    """The largest 1, 2 or 5 × 10^k metres not above ``max_m`` (for a scale bar)."""
    if not math.isfinite(max_m) or max_m <= 0:
        return 0.0
    exp = math.floor(math.log10(max_m))
    for step in (5.0, 2.0, 1.0):
        value = step * 10.0**exp
        if value <= max_m * (1 + 1e-9):
            return value
    return 10.0**exp


def _label(
    img: npt.NDArray[np.uint8],
    text: str,
    org: tuple[int, int],
    scale: float,
    color: tuple[int, int, int],
) -> None:
    thick = max(1, round(scale * 2))
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    x, y = org
    y = max(y, h + base + 2)
    cv2.rectangle(img, (x, y - h - base - 2), (x + w + 4, y + 2), BLACK, -1)
    cv2.putText(
        img, text, (x + 2, y - base), cv2.FONT_HERSHEY_SIMPLEX, scale, color, thick, cv2.LINE_AA
    )


def annotate(
    frame: npt.NDArray[np.uint8],
    boxes: Sequence[Box],
    *,
    target_track_id: int | None,
    fix_text: str,
    sigma_m: float,
    gsd_m: float | None,
    max_width: int = 1600,
    confidence: float | None = None,
    info_text: str = "",
    image_up_deg: float | None = None,
) -> npt.NDArray[np.uint8]:
    """Return an annotated BGR copy of ``frame`` (shrunk to ``max_width`` if wider).

    ``confidence``: the number the target's label shows (default its box score);
    ``info_text``: a second line under ``fix_text`` (time, altitude); ``image_up_deg``: the
    bearing of image-up on the ground (0 = north, clockwise), which turns the north arrow.
    """
    img: npt.NDArray[np.uint8]
    if frame.ndim == 2:
        img = np.asarray(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    elif frame.ndim == 3 and frame.shape[2] == 3:
        img = np.array(frame, dtype=np.uint8, copy=True)
    else:
        raise ValueError(f"frame must be H×W or H×W×3, got shape {frame.shape}")
    k = 1.0
    if img.shape[1] > max_width:
        k = max_width / img.shape[1]
        size = (max_width, max(1, round(img.shape[0] * k)))
        img = np.asarray(cv2.resize(img, size, interpolation=cv2.INTER_AREA), dtype=np.uint8)
    height, width = img.shape[:2]
    scale = max(0.4, width / 1600)
    thick = max(1, round(width / 640))
    gsd = gsd_m / k if gsd_m is not None and gsd_m > 0 and math.isfinite(gsd_m) else None

    target: tuple[int, int, int] | None = None
    """The target's feet (x, y) and box top (y), in drawn pixels."""
    for box in boxes:
        is_target = target_track_id is not None and box.track_id == target_track_id
        color = TARGET if is_target else OTHER
        p1 = (round(box.x1 * k), round(box.y1 * k))
        p2 = (round(box.x2 * k), round(box.y2 * k))
        cv2.rectangle(img, p1, p2, color, thick + (1 if is_target else 0))
        tid = f"#{box.track_id} " if box.track_id is not None else ""
        score = confidence if is_target and confidence is not None else box.score
        _label(img, f"{tid}{score:.2f}", (p1[0], p1[1] - 2), scale * 0.8, color)
        if is_target:
            target = ((p1[0] + p2[0]) // 2, p2[1], p1[1])
    if target is not None and gsd is not None and sigma_m > 0:
        feet = target[:2]
        radius = max(2, round(sigma_m / gsd))
        cv2.circle(img, feet, radius, TARGET, thick, cv2.LINE_AA)
        cv2.drawMarker(img, feet, TARGET, cv2.MARKER_CROSS, max(8, radius // 3), thick)

    _label(img, fix_text, (8, 8), scale, WHITE)
    if info_text:
        (_, line_h), base = cv2.getTextSize(fix_text or "x", cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        _label(img, info_text, (8, 8 + 2 * (line_h + base) + 8), scale * 0.8, WHITE)
    if image_up_deg is not None and math.isfinite(image_up_deg):
        _north_arrow(img, image_up_deg, max(14, round(height / 18)), scale)
    if target is not None and gsd is not None:
        _scale_bar(img, target, gsd, scale, thick)
    return img


def _scale_bar(
    img: npt.NDArray[np.uint8], target: tuple[int, int, int], gsd: float, scale: float, thick: int
) -> None:
    """A 1/2/5 × 10^k m bar centred under the target's feet (above its box when the feet are
    at the bottom edge): the ground scale ``gsd`` holds there, not in a corner."""
    height, width = img.shape[:2]
    length_m = nice_length_m(min(width * 0.2, 400) * gsd)
    bar_px = round(length_m / gsd) if length_m > 0 else 0
    if bar_px < 4:
        return
    x_feet, y_feet, y_top = target
    x0 = min(max(4, x_feet - bar_px // 2), max(4, width - bar_px - 4))
    y0 = y_feet + 14 + thick
    if y0 + 8 > height:
        y0 = y_top - 26 - thick
    for color, extra in ((BLACK, 2), (WHITE, 0)):  # outlined, so the circle stays visible
        cv2.line(img, (x0, y0), (x0 + bar_px, y0), color, thick + 1 + extra)
        for x in (x0, x0 + bar_px):
            cv2.line(img, (x, y0 - 6), (x, y0 + 4), color, thick + extra)
    text = f"{length_m:g} m" if length_m >= 1 else f"{length_m * 100:g} cm"
    _label(img, text, (x0 + bar_px + 8, y0 + 4), scale * 0.8, WHITE)


def _north_arrow(img: npt.NDArray[np.uint8], image_up_deg: float, r: int, scale: float) -> None:
    """A compass needle on a black disc in the top-right corner, its north half red (and a red
    "N" beside the disc): image-up points to ``image_up_deg``, so north is that angle
    anticlockwise from up."""
    width = img.shape[1]
    cx, cy = width - r - 10, r + 10
    a = math.radians(image_up_deg)
    dx, dy = -math.sin(a), -math.cos(a)  # north, in image x right, y down

    def at(along: float, across: float = 0.0) -> tuple[float, float]:
        return cx + r * (dx * along - dy * across), cy + r * (dy * along + dx * across)

    cv2.circle(img, (cx, cy), r, BLACK, -1, cv2.LINE_AA)
    for tip, color in ((0.85, TARGET), (-0.85, WHITE)):
        half = np.array([at(tip), at(0, 0.25), at(0, -0.25)])
        cv2.fillConvexPoly(img, np.round(half).astype(np.int32), color, cv2.LINE_AA)
    (w, h), base = cv2.getTextSize("N", cv2.FONT_HERSHEY_SIMPLEX, scale * 0.8, 1)
    _label(img, "N", (cx - r - w - 14, cy + (h + base) // 2), scale * 0.8, TARGET)


def encode_jpeg(img: npt.NDArray[np.uint8], quality: int = 85) -> bytes:
    """JPEG bytes of a BGR image."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return bytes(buf.tobytes())
