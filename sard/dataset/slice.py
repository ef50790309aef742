"""Slicing-aided training data (SAHI's recipe): native-resolution crops of a labelled set.

A drone frame downscaled to the model input shrinks a 14 px person to 10 px, below what the
detector learns from. Cut into tiles at native resolution, the same person is 14 px at the
input, as it is when the daemon tiles the frame in flight: the tiles are laid out by
`sard.detect.tiling.square_tiles`, the rule the detector's ``auto`` plan uses, so training and
inference see the same windows.

A box cut by a tile edge is kept (clipped) when at least ``min_visible`` of its area is inside;
a smaller fragment is painted over with the letterbox grey (114) instead of being left
unlabelled, so the model is never taught that half a person is background.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sard.dataset.labels import Box, list_images, read_yolo_labels, write_yolo_labels
from sard.detect.tiling import square_tiles
from sard.errors import InputError

PAD_GREY = 114
"""The letterbox pad value of the bundled models: a painted-over fragment looks like padding."""

Window = tuple[int, int, int, int]
PixelBox = tuple[int, float, float, float, float]
"""``cls, x0, y0, x1, y1`` in source pixels."""


def to_pixels(box: Box, width: int, height: int) -> PixelBox:
    cx, cy, w, h = box.cx * width, box.cy * height, box.w * width, box.h * height
    return (box.cls, cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)


def cut(
    boxes: Sequence[PixelBox], window: Window, min_visible: float
) -> tuple[list[Box], list[Window]]:
    """The boxes of one tile, normalised to it, and the fragments to paint over (tile pixels).

    A box counts as visible by the share of its area inside the window; a box of zero area is
    dropped.
    """
    wx0, wy0, wx1, wy1 = window
    tw, th = wx1 - wx0, wy1 - wy0
    kept: list[Box] = []
    masked: list[Window] = []
    for cls, x0, y0, x1, y1 in boxes:
        area = (x1 - x0) * (y1 - y0)
        ix0, iy0, ix1, iy1 = max(x0, wx0), max(y0, wy0), min(x1, wx1), min(y1, wy1)
        if area <= 0 or ix1 <= ix0 or iy1 <= iy0:
            continue
        if (ix1 - ix0) * (iy1 - iy0) >= min_visible * area:
            kept.append(
                Box(cls, ((ix0 + ix1) / 2 - wx0) / tw, ((iy0 + iy1) / 2 - wy0) / th,
                    (ix1 - ix0) / tw, (iy1 - iy0) / th)
            )  # fmt: skip
        else:
            masked.append(
                (math.floor(ix0 - wx0), math.floor(iy0 - wy0),
                 math.ceil(ix1 - wx0), math.ceil(iy1 - wy0))
            )  # fmt: skip
    return kept, masked


@dataclass
class SliceResult:
    dest: Path
    images: int = 0
    tiles: int = 0
    empty_tiles: int = 0
    boxes: int = 0
    masked: int = 0
    splits: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "dest": str(self.dest)}


def slice_dataset(
    src: Path,
    dest: Path,
    *,
    tile: int,
    overlap: float = 0.2,
    min_visible: float = 0.5,
    splits: Sequence[str] = (),
    full_frame: bool = False,
) -> SliceResult:
    """Write the tiles of ``src`` (a sard dataset folder) to ``dest`` in the same layout.

    ``splits`` names split lists of ``src`` (``splits/<name>.txt``); each gets a list of its
    images' tiles, so a split by sequence stays one. ``full_frame`` also lists the whole frame
    (as a symlink), which the detector runs beside the tiles by default.
    """
    if not 32 <= tile <= 8192 or not 0.0 <= overlap < 0.9 or not 0.0 < min_visible <= 1.0:
        raise InputError("tile must be 32..8192 px, overlap in [0, 0.9), min-visible in (0, 1]")
    members = {name: _split_members(src, name) for name in splits}
    images = list_images(src / "images")
    if not images:
        raise InputError(f"{src}/images: no images")
    (dest / "images").mkdir(parents=True, exist_ok=True)
    (dest / "labels").mkdir(parents=True, exist_ok=True)
    if (src / "classes.txt").is_file():
        (dest / "classes.txt").write_bytes((src / "classes.txt").read_bytes())
    result = SliceResult(dest)
    lists: dict[str, list[str]] = {name: [] for name in splits}
    meta: list[dict[str, Any]] = []
    for path in images:
        frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if frame is None:
            raise InputError(f"{path}: not a readable image")
        height, width = frame.shape[:2]
        boxes = [
            to_pixels(b, width, height)
            for b in read_yolo_labels(src / "labels" / f"{path.stem}.txt")
        ]
        names: list[str] = []
        if full_frame:
            names.append(_link_whole(path, src, dest))
            meta.append(_row(path.stem, path.stem, (0, 0, width, height), len(boxes)))
        for window in square_tiles(width, height, tile, overlap):
            name, kept, n_masked = _write_tile(
                frame, path, dest, window, boxes=boxes, min_visible=min_visible
            )
            names.append(name)
            meta.append(_row(Path(name).stem, path.stem, window, len(kept)))
            result.tiles += 1
            result.empty_tiles += not kept
            result.boxes += len(kept)
            result.masked += n_masked
        result.images += 1
        for split_name, stems in members.items():
            if path.stem in stems:
                lists[split_name] += names
    _write_meta(dest / "meta.csv", meta, src / "meta.csv")
    if splits:
        (dest / "splits").mkdir(exist_ok=True)
    for split_name, names in lists.items():
        (dest / "splits" / f"{split_name}.txt").write_text(
            "".join(f"images/{n}\n" for n in names), encoding="utf-8"
        )
        result.splits[split_name] = len(names)
    return result


def _split_members(src: Path, name: str) -> set[str]:
    path = src / "splits" / f"{name}.txt"
    if not path.is_file():
        raise InputError(
            f"{path}: no such split list (--split takes a name in {src / 'splits'}/, e.g. train)"
        )
    return {
        Path(line.strip()).stem
        for line in path.read_text(encoding="utf-8").splitlines()
        if line.strip()
    }


def _write_tile(
    frame: np.ndarray[Any, Any],
    path: Path,
    dest: Path,
    window: Window,
    *,
    boxes: Sequence[PixelBox],
    min_visible: float,
) -> tuple[str, list[Box], int]:
    x0, y0, x1, y1 = window
    crop = frame[y0:y1, x0:x1].copy()
    kept, masked = cut(boxes, window, min_visible)
    for mx0, my0, mx1, my1 in masked:
        crop[max(0, my0) : my1, max(0, mx0) : mx1] = PAD_GREY
    stem = f"{path.stem}__x{x0}_y{y0}"
    suffix = ".png" if path.suffix.lower() == ".png" else ".jpg"
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if suffix == ".jpg" else []
    if not cv2.imwrite(str(dest / "images" / f"{stem}{suffix}"), crop, params):
        raise InputError(f"{dest}/images: cannot write {stem}{suffix}")
    write_yolo_labels(dest / "labels" / f"{stem}.txt", kept)
    return f"{stem}{suffix}", kept, len(masked)


def _link_whole(path: Path, src: Path, dest: Path) -> str:
    target = dest / "images" / path.name
    if not target.exists():
        target.symlink_to(path.resolve())
    labels = src / "labels" / f"{path.stem}.txt"
    (dest / "labels" / f"{path.stem}.txt").write_bytes(
        labels.read_bytes() if labels.is_file() else b""
    )
    return path.name


def _row(stem: str, source: str, window: Window, n: int) -> dict[str, Any]:
    x0, y0, x1, y1 = window
    return {"stem": stem, "source": source, "x0": x0, "y0": y0, "width": x1 - x0,
            "height": y1 - y0, "n_person": n}  # fmt: skip


def _write_meta(path: Path, rows: list[dict[str, Any]], source_meta: Path) -> None:
    """meta.csv of the tiles, with the source frame's own columns (sequence, altitude…) joined,
    so `sard dataset split --by` groups tiles as it grouped their frames."""
    extra: dict[str, dict[str, str]] = {}
    if source_meta.is_file():
        with source_meta.open(encoding="utf-8", newline="") as fh:
            extra = {r["stem"]: r for r in csv.DictReader(fh) if "stem" in r}
    own = list(rows[0]) if rows else []
    more = [c for c in next(iter(extra.values()), {}) if c not in own]
    with path.open("w", encoding="utf-8", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=own + more)
        writer.writeheader()
        for row in rows:
            writer.writerow({**row, **{c: extra.get(row["source"], {}).get(c, "") for c in more}})
