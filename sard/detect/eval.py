"""Accuracy of a detector on a YOLO-format person dataset, scored by faster-coco-eval.

A dataset is a folder with ``images/`` and ``labels/`` (``cls cx cy w h`` normalised, class 0 =
person), a ``data.yaml`` (its ``val``/``test`` entry), or with ``split`` a text file of image
paths relative to the dataset folder (the layout of ``../shared/data/aerial/*``). Detections
are made at a low threshold so the COCO AP sweeps the whole curve; precision, recall and F1 are
read at the operating threshold from faster-coco-eval's own IoU-0.5 matches.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from faster_coco_eval import COCO, COCOeval_faster
from tqdm import tqdm

from sard.detect.bootstrap import IOU_THRESHOLDS, ImageMatches, f_beta
from sard.detect.quantize import IMAGE_EXT
from sard.errors import InputError

tqdm.monitor_interval = 0  # no monitor thread outliving the progress bar

EVAL_CONF = 0.001
"""Detections below this never count (COCO practice)."""


@dataclass(frozen=True, slots=True)
class Sample:
    image: Path
    boxes: list[tuple[float, float, float, float]]
    """Ground-truth person boxes, normalised (cx, cy, w, h)."""


@dataclass(frozen=True, slots=True)
class EvalResult:
    images: int
    instances: int
    detections: int
    conf: float
    precision: float
    recall: float
    f1: float
    map50: float
    map50_95: float
    map50_95_small: float
    map50_95_medium: float
    recall_small: float
    recall_medium: float
    unreadable: int
    seconds: float
    matches: tuple[ImageMatches, ...] = field(default=(), repr=False, compare=False)
    """Per readable image, in order: what `sard.detect.bootstrap` resamples."""

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "matches"}


def _label_path(image: Path) -> Path:
    parts = list(image.parts)
    for i in range(len(parts) - 1, -1, -1):
        if parts[i] == "images":
            parts[i] = "labels"
            return Path(*parts).with_suffix(".txt")
    return image.with_suffix(".txt")


def _read_labels(path: Path, classes: tuple[int, ...]) -> list[tuple[float, float, float, float]]:
    if not path.is_file():
        return []
    boxes = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        try:
            cls, cx, cy, w, h = int(float(fields[0])), *map(float, fields[1:5])
        except (ValueError, TypeError) as err:
            raise InputError(f"{path}:{n}: expected 'cls cx cy w h'") from err
        if cls in classes:
            boxes.append((cx, cy, w, h))
    return boxes


def _yaml_value(text: str, key: str) -> str | None:
    """The scalar value of a top-level ``key:`` in a simple data.yaml (no YAML dependency)."""
    for line in text.splitlines():
        if line.startswith(f"{key}:"):
            value = line.split(":", 1)[1].split("#", 1)[0].strip().strip("'\"")
            return value or None
    return None


def _from_list(root: Path, listing: Path) -> list[Path]:
    if not listing.is_file():
        raise InputError(f"{listing}: split file not found")
    out = []
    for line in listing.read_text().splitlines():
        entry = line.strip()
        if entry and not entry.startswith("#"):
            path = Path(entry)
            out.append(path if path.is_absolute() else (root / path).resolve())
    return out


def _from_dir(directory: Path) -> list[Path]:
    return sorted(p for p in directory.rglob("*") if p.suffix.lower() in IMAGE_EXT)


def load_dataset(
    dataset: Path,
    split: Path | str | None = None,
    classes: tuple[int, ...] = (0,),
    limit: int | None = None,
) -> list[Sample]:
    """The samples of ``dataset`` (see the module doc); ``limit`` keeps an even subset."""
    if not dataset.exists():
        raise InputError(f"{dataset}: dataset not found")
    if split is not None:
        listing = Path(split)
        if not listing.is_file() and (dataset / "splits" / f"{split}.txt").is_file():
            listing = dataset / "splits" / f"{split}.txt"
        root = dataset if dataset.is_dir() else dataset.parent
        images = _from_list(root, listing)
    elif dataset.is_file() and dataset.suffix in (".yaml", ".yml"):
        text = dataset.read_text()
        root = Path(_yaml_value(text, "path") or ".")
        root = root if root.is_absolute() else (dataset.parent / root)
        entry = _yaml_value(text, "val") or _yaml_value(text, "test")
        if entry is None:
            raise InputError(f"{dataset}: no 'val' or 'test' entry")
        target = root / entry
        images = _from_list(root, target) if target.is_file() else _from_dir(target)
    elif (dataset / "images").is_dir():
        images = _from_dir(dataset / "images")
    else:
        raise InputError(f"{dataset}: expected images/ + labels/, a data.yaml, or --split LIST")
    if not images:
        raise InputError(f"{dataset}: no images")
    if limit is not None and len(images) > limit:
        step = len(images) / limit
        images = [images[int(i * step)] for i in range(limit)]
    return [Sample(p, _read_labels(_label_path(p), classes)) for p in images]


DetectFn = Callable[[np.ndarray[Any, Any]], list[tuple[tuple[float, float, float, float], float]]]


def evaluate(
    detect: DetectFn, samples: list[Sample], conf: float, *, progress: bool = True
) -> EvalResult:
    """Run ``detect`` (BGR image → [(xyxy source px, score)]) over ``samples`` and score it."""
    t0 = time.perf_counter()
    images: list[dict[str, Any]] = []
    gts: list[dict[str, Any]] = []
    dts: list[dict[str, Any]] = []
    unreadable = 0
    spans: list[tuple[int, int, Sample]] = []  # per image: first detection, end, sample
    bar = tqdm(samples, desc="eval", unit="img", file=sys.stderr, disable=not progress)
    for image_id, sample in enumerate(bar, 1):
        frame = cv2.imread(str(sample.image), cv2.IMREAD_COLOR)
        if frame is None:
            unreadable += 1
            continue
        h, w = frame.shape[:2]
        images.append({"id": image_id, "width": w, "height": h, "file_name": str(sample.image)})
        for cx, cy, bw, bh in sample.boxes:
            box = [(cx - bw / 2) * w, (cy - bh / 2) * h, bw * w, bh * h]
            gts.append(
                {
                    "id": len(gts) + 1,
                    "image_id": image_id,
                    "bbox": box,
                    "area": box[2] * box[3],
                    "category_id": 1,
                    "iscrowd": 0,
                }
            )
        first = len(dts)
        found = sorted(detect(np.asarray(frame, dtype=np.uint8)), key=lambda d: -d[1])
        for (x1, y1, x2, y2), score in found:
            if score >= EVAL_CONF:
                dts.append(
                    {
                        "image_id": image_id,
                        "category_id": 1,
                        "score": score,
                        "bbox": [x1, y1, x2 - x1, y2 - y1],
                    }
                )
        spans.append((first, len(dts), sample))
    bar.close()
    if not images:
        raise InputError("no readable images in the dataset")
    stats, verdicts = _coco(images, gts, dts)
    above = [i for i, d in enumerate(dts, 1) if d["score"] >= conf]
    tp = sum(1 for i in above if i in verdicts[0])
    precision = tp / len(above) if above else 0.0
    recall = tp / len(gts) if gts else 0.0
    f1 = f_beta(precision, recall)
    matches = tuple(
        ImageMatches(
            np.array([d["score"] for d in dts[lo:hi]], dtype=np.float64),
            np.array([[i in v for i in range(lo + 1, hi + 1)] for v in verdicts], dtype=bool),
            len(sample.boxes),
            str(sample.image),
        )
        for lo, hi, sample in spans
    )
    return EvalResult(
        images=len(images),
        instances=len(gts),
        detections=len(above),
        conf=conf,
        precision=precision,
        recall=recall,
        f1=f1,
        map50=stats["AP_50"],
        map50_95=stats["AP_all"],
        map50_95_small=stats["AP_small"],
        map50_95_medium=stats["AP_medium"],
        recall_small=stats["AR_small"],
        recall_medium=stats["AR_medium"],
        unreadable=unreadable,
        seconds=time.perf_counter() - t0,
        matches=matches,
    )


def _coco(
    images: list[dict[str, Any]], gts: list[dict[str, Any]], dts: list[dict[str, Any]]
) -> tuple[dict[str, float], list[set[int]]]:
    """COCO stats, and per IoU threshold the ids (1-based, ``dts`` order) of true detections."""
    gt = COCO({"images": images, "annotations": gts, "categories": [{"id": 1, "name": "person"}]})
    if not dts:
        zero = {
            k: 0.0 for k in ("AP_all", "AP_50", "AP_small", "AP_medium", "AR_small", "AR_medium")
        }
        return zero, [set() for _ in IOU_THRESHOLDS]
    dt = gt.loadRes([dict(d) for d in dts])
    ev = COCOeval_faster(gt, dt, "bbox", extra_calc=True, print_function=lambda *_: None)
    ev.params.maxDets = [1, 10, 300]
    ev.evaluate()
    ev.accumulate()
    ev.summarize()
    stats = {k: float(v) for k, v in ev.stats_as_dict.items()}
    # The matches of the full run pool all ten IoU thresholds (a detection that lost a person at
    # 0.5 may win it at 0.75), so each threshold's verdicts come from a run at it alone.
    verdicts = []
    for threshold in IOU_THRESHOLDS:
        one = COCOeval_faster(gt, dt, "bbox", extra_calc=True, print_function=lambda *_: None)
        one.params.iouThrs = np.array([threshold])
        one.params.maxDets = [300]
        one.evaluate()
        one.accumulate()
        verdicts.append({int(k.split("_", 1)[0]) for k in one.eval["matched"]})
    return stats, verdicts
