"""Dataset statistics: images, boxes, and the box sizes the detector will see at its input size.

Sizes are in pixels *after* letterboxing the image to ``imgsz`` (scale = imgsz / max(width,
height)), because that, not the source resolution, decides whether a stride-8 head can find a
person: at 640 input most aerial people are 10-15 px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sard.dataset.labels import image_size, list_images, read_yolo_labels
from sard.errors import InputError

SIZE_BINS = (0, 8, 16, 32, 64, 128)
"""Histogram bin lower edges of sqrt(w*h) in input pixels; the last bin is open-ended."""


@dataclass(frozen=True, slots=True)
class DatasetStats:
    images: int
    empty_images: int
    boxes: int
    per_class: dict[str, int]
    imgsz: int
    size_histogram: dict[str, int]
    median_w: float | None
    median_h: float | None
    coco_small_medium_large: tuple[int, int, int]

    def as_dict(self) -> dict[str, Any]:
        s, m, lg = self.coco_small_medium_large
        return {
            "images": self.images,
            "empty_images": self.empty_images,
            "boxes": self.boxes,
            "per_class": self.per_class,
            "imgsz": self.imgsz,
            "size_histogram_px": self.size_histogram,
            "median_box_px": [self.median_w, self.median_h],
            "coco_sizes": {"small": s, "medium": m, "large": lg},
        }


def bin_label(i: int) -> str:
    lo = SIZE_BINS[i]
    return f"{lo}-{SIZE_BINS[i + 1]}" if i + 1 < len(SIZE_BINS) else f"{lo}+"


def resolve_images(folder: Path, split_list: Path | None) -> list[Path]:
    """The images of a split list (lines relative to ``folder``), or all of ``folder/images``."""
    if not folder.is_dir():
        raise InputError(f"{folder}: no such directory")
    if split_list is None:
        return list_images(folder / "images")
    if not split_list.is_file():
        raise InputError(f"{split_list}: no such file")
    out = []
    for lineno, raw in enumerate(split_list.read_text(encoding="utf-8").splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        p = folder / line.removeprefix("./")
        if not p.is_file():
            raise InputError(f"{split_list}:{lineno}: no image {p}")
        out.append(p)
    return out


def dataset_stats(
    folder: Path, *, split_list: Path | None = None, imgsz: int = 640
) -> DatasetStats:
    """Count images and boxes of ``folder`` (or one split) and histogram box sizes at ``imgsz``."""
    if imgsz <= 0:
        raise InputError(f"--imgsz must be > 0, got {imgsz}")
    names_file = folder / "classes.txt"
    names = (
        [n.strip() for n in names_file.read_text(encoding="utf-8").splitlines() if n.strip()]
        if names_file.exists()
        else []
    )
    images = resolve_images(folder, split_list)
    per_class: dict[str, int] = {}
    hist = [0] * len(SIZE_BINS)
    widths: list[float] = []
    heights: list[float] = []
    sml = [0, 0, 0]
    empty = 0
    for img in images:
        boxes = read_yolo_labels(folder / "labels" / f"{img.stem}.txt")
        if not boxes:
            empty += 1
            continue
        w_img, h_img = image_size(img)
        scale = imgsz / max(w_img, h_img)
        for b in boxes:
            name = names[b.cls] if b.cls < len(names) else str(b.cls)
            per_class[name] = per_class.get(name, 0) + 1
            w, h = b.w * w_img * scale, b.h * h_img * scale
            widths.append(w)
            heights.append(h)
            side = math.sqrt(w * h)
            hist[max(i for i, lo in enumerate(SIZE_BINS) if side >= lo)] += 1
            area = w * h
            sml[0 if area < 32**2 else 1 if area < 96**2 else 2] += 1
    return DatasetStats(
        images=len(images),
        empty_images=empty,
        boxes=len(widths),
        per_class=per_class,
        imgsz=imgsz,
        size_histogram={bin_label(i): n for i, n in enumerate(hist)},
        median_w=_median(widths),
        median_h=_median(heights),
        coco_small_medium_large=(sml[0], sml[1], sml[2]),
    )


def _median(values: list[float]) -> float | None:
    if not values:
        return None
    s = sorted(values)
    mid = len(s) // 2
    return s[mid] if len(s) % 2 else (s[mid - 1] + s[mid]) / 2
