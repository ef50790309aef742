"""The YOLO label layout sard's dataset tools write and read, and image-size probing.

A dataset folder is ``images/<stem>.<ext>`` plus ``labels/<stem>.txt`` (one ``cls cx cy w h``
line per box, normalised to the image size, class ids index ``classes.txt``), with optional
split lists under ``splits/<name>.txt`` (image paths relative to the folder). That is the layout of
``../shared/data/aerial/*`` and what Ultralytics trains from.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import cv2

from sard.errors import InputError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
"""Image files the tools pick up (case-insensitive)."""


@dataclass(frozen=True, slots=True)
class Box:
    """One labelled object: class id and a normalised centre/size box (all in 0..1)."""

    cls: int
    cx: float
    cy: float
    w: float
    h: float


def box_from_pixels(
    cls: int, xywh: tuple[float, float, float, float], width: int, height: int
) -> Box:
    """Normalise a top-left ``x, y, w, h`` pixel box to YOLO, clipped to the image."""
    x, y, w, h = xywh
    x0, y0 = max(0.0, x), max(0.0, y)
    x1, y1 = min(float(width), x + w), min(float(height), y + h)
    return Box(
        cls, (x0 + x1) / 2 / width, (y0 + y1) / 2 / height, (x1 - x0) / width, (y1 - y0) / height
    )


def format_box(box: Box) -> str:
    """One YOLO label line (6 decimals: 0.001 px at 1920 px)."""
    return f"{box.cls} {box.cx:.6f} {box.cy:.6f} {box.w:.6f} {box.h:.6f}"


def read_yolo_labels(path: Path) -> list[Box]:
    """Read a YOLO label file; a missing file means an image without objects.

    Raises InputError naming ``file:line`` for a line that is not ``cls cx cy w h`` with an integer
    class and coordinates in 0..1.
    """
    if not path.exists():
        return []
    boxes: list[Box] = []
    for lineno, raw in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 5:
            raise InputError(f"{path}:{lineno}: expected 'cls cx cy w h', got {len(parts)} fields")
        try:
            cls = int(parts[0])
            cx, cy, w, h = (float(p) for p in parts[1:])
        except ValueError as err:
            raise InputError(f"{path}:{lineno}: not a number: {line!r}") from err
        if cls < 0 or not all(0.0 <= v <= 1.0 for v in (cx, cy, w, h)):
            raise InputError(
                f"{path}:{lineno}: class must be >= 0 and coordinates in 0..1: {line!r}"
            )
        boxes.append(Box(cls, cx, cy, w, h))
    return boxes


def write_yolo_labels(path: Path, boxes: list[Box]) -> None:
    """Write ``boxes`` as a YOLO label file (an empty file for an image without objects)."""
    path.write_text("".join(format_box(b) + "\n" for b in boxes), encoding="utf-8")


def list_images(folder: Path) -> list[Path]:
    """Image files directly in ``folder``, sorted by name."""
    if not folder.is_dir():
        raise InputError(f"{folder}: no such directory")
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


def image_size(path: Path) -> tuple[int, int]:
    """``(width, height)`` of a PNG or JPEG from its header (no decoding); others via OpenCV."""
    try:
        with path.open("rb") as f:
            head = f.read(26)
            if head.startswith(b"\x89PNG\r\n\x1a\n") and head[12:16] == b"IHDR":
                w, h = struct.unpack(">II", head[16:24])
                return int(w), int(h)
            if head.startswith(b"\xff\xd8"):
                f.seek(2)
                return _jpeg_size(f.read(), path)
    except OSError as err:
        raise InputError(f"{path}: cannot read image: {err.strerror}") from err
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: not a readable image")
    return int(img.shape[1]), int(img.shape[0])


_SOF_MARKERS = frozenset(
    {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
)


def _jpeg_size(data: bytes, path: Path) -> tuple[int, int]:
    i = 0
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            i += 1
            continue
        marker = data[i + 1]
        if marker == 0xFF:
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xDA)):
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if marker in _SOF_MARKERS:
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return int(w), int(h)
        i += 2 + length
    raise InputError(f"{path}: JPEG without a frame header")
