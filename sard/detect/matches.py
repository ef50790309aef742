"""An eval's per-image matches on disk, so two runs with different options can be paired.

`sard eval --save-matches FILE` writes one; `sard eval --against FILE` reads it back and
compares the current run with it image by image (`sard.detect.bootstrap.paired`). The file is
JSON: the run's summary record (model, size, tiling, threshold, metrics) and, per readable
image, its path, person count, each detection's score, and its verdict at each of COCO's ten
IoU thresholds (rows 0.5 … 0.95).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sard.detect.bootstrap import IOU_THRESHOLDS, ImageMatches
from sard.errors import InputError

FORMAT = "sard-eval-matches/1"


def save_matches(path: Path, record: dict[str, Any], matches: Sequence[ImageMatches]) -> None:
    doc = {
        "format": FORMAT,
        "record": record,
        "images": [
            {
                "image": m.image,
                "instances": m.instances,
                "scores": [round(float(s), 6) for s in m.scores],
                "tp": np.atleast_2d(m.tp).astype(bool).tolist(),
            }
            for m in matches
        ],
    }
    try:
        path.write_text(json.dumps(doc, separators=(",", ":")))
    except OSError as err:
        raise InputError(f"{path}: cannot write matches ({err.strerror})") from err


def load_matches(path: Path) -> tuple[dict[str, Any], tuple[ImageMatches, ...]]:
    """The record and matches of a ``--save-matches`` file; a one-line reason if it is not one."""
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError as err:
        raise InputError(f"{path}: matches file not found") from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"{path}: not a matches file ({err})") from err
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"{path}: not a matches file (expected format {FORMAT!r})")
    try:
        record = dict(doc["record"])
        out = []
        for entry in doc["images"]:
            scores = np.array(entry["scores"], dtype=np.float64)
            tp = np.array(entry["tp"], dtype=bool)
            instances = int(entry["instances"])
            rows_ok = tp.ndim == 2 and tp.shape[0] in (1, IOU_THRESHOLDS.size)
            if scores.ndim != 1 or not rows_ok or tp.shape[1] != scores.size or instances < 0:
                raise ValueError("scores and tp do not agree, or a negative count")
            if not all(math.isfinite(s) for s in scores):
                raise ValueError("a score is not finite")
            out.append(ImageMatches(scores, tp, instances, str(entry["image"])))
        float(record["conf"])
    except (KeyError, TypeError, ValueError) as err:
        raise InputError(f"{path}: corrupt matches file ({err})") from err
    return record, tuple(out)
