"""Decoders for the common single-stage heads, straight to candidate person boxes.

Each decoder takes the raw output tensor, keeps only the person classes above the score
threshold (before any box arithmetic, so the cost scales with candidates, not anchors) and
returns ``Candidates``: xyxy boxes in model-input pixels, scores and class ids.

- ``ultralytics`` (YOLOv8/YOLO11): ``[1, 4+nc, N]`` = cx, cy, w, h (input px), class scores.
- ``yolov5``: ``[1, N, 5+nc]`` = cx, cy, w, h (input px), objectness, class scores;
  score = obj × cls.
- ``yolox``: ``[1, N, 5+nc]`` raw grid output: xy = (p + grid)·stride, wh = exp(p)·stride over
  strides 8/16/32 (row-major cells, level by level); obj and cls already sigmoid.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from sard.errors import ModelError

FloatArray = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class Candidates:
    """Boxes before NMS: ``boxes`` [K, 4] xyxy input px, ``scores`` [K], ``class_ids`` [K]."""

    boxes: FloatArray
    scores: FloatArray
    class_ids: IntArray

    def __len__(self) -> int:
        return int(self.scores.shape[0])


def empty() -> Candidates:
    return Candidates(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64))


def _best(scores: FloatArray, classes: IntArray) -> tuple[FloatArray, IntArray]:
    """Per anchor, the best of the kept classes: scores [C, N] → ([N], ids [N])."""
    if scores.shape[0] == 1:
        return scores[0], np.full(scores.shape[1], classes[0], np.int64)
    arg = scores.argmax(axis=0)
    return scores[arg, np.arange(scores.shape[1])], classes[arg]


def _cxcywh_to_xyxy(b: FloatArray) -> FloatArray:
    out = np.empty_like(b)
    half_w, half_h = b[:, 2] / 2, b[:, 3] / 2
    out[:, 0] = b[:, 0] - half_w
    out[:, 1] = b[:, 1] - half_h
    out[:, 2] = b[:, 0] + half_w
    out[:, 3] = b[:, 1] + half_h
    return out


def _check(out: FloatArray, dims: int, axis: int, nc: int, head: str) -> None:
    if out.ndim != 3 or out.shape[0] != 1 or out.shape[axis] != dims + nc:
        raise ModelError(
            f"{head} head: output shape {list(out.shape)} does not fit {nc} classes "
            f"(expected {f'[1, {dims + nc}, N]' if axis == 1 else f'[1, N, {dims + nc}]'})"
        )


def decode_ultralytics(out: FloatArray, conf: float, classes: IntArray, nc: int) -> Candidates:
    """YOLOv8/YOLO11 ``[1, 4+nc, N]``."""
    _check(out, 4, 1, nc, "ultralytics")
    p = out[0]
    scores, ids = _best(p[4 + classes], classes)
    keep = np.flatnonzero(scores >= conf)
    if keep.size == 0:
        return empty()
    boxes = _cxcywh_to_xyxy(np.ascontiguousarray(p[:4, keep].T))
    return Candidates(boxes, scores[keep].astype(np.float32), ids[keep])


def _objectness_scored(
    p: FloatArray, conf: float, classes: IntArray
) -> tuple[IntArray, FloatArray, IntArray] | None:
    """Rows of ``[N, 5+nc]`` whose objectness × class score reaches ``conf``: (rows, scores,
    class ids), or None. Shared by the YOLOv5 and YOLOX layouts."""
    obj = p[:, 4]
    pre = np.flatnonzero(obj >= conf)  # obj × cls ≤ obj: a cheap first cut
    if pre.size == 0:
        return None
    scores, ids = _best(p[pre][:, 5 + classes].T * obj[pre], classes)
    keep = scores >= conf
    if not keep.any():
        return None
    return pre[keep], scores[keep].astype(np.float32), ids[keep]


def decode_yolov5(out: FloatArray, conf: float, classes: IntArray, nc: int) -> Candidates:
    """YOLOv5 ``[1, N, 5+nc]``: score = objectness × class score."""
    _check(out, 5, 2, nc, "yolov5")
    p = out[0]
    found = _objectness_scored(p, conf, classes)
    if found is None:
        return empty()
    rows, scores, ids = found
    return Candidates(_cxcywh_to_xyxy(p[rows, :4]), scores, ids)


@lru_cache(maxsize=16)
def yolox_grid(in_h: int, in_w: int, strides: tuple[int, ...]) -> tuple[FloatArray, FloatArray]:
    """Cell origins ``[N, 2]`` (x, y) and strides ``[N, 1]`` of a YOLOX head at one input size."""
    grids, steps = [], []
    for s in strides:
        gh, gw = in_h // s, in_w // s
        ys, xs = np.meshgrid(np.arange(gh), np.arange(gw), indexing="ij")
        grids.append(np.stack((xs.ravel(), ys.ravel()), axis=1))
        steps.append(np.full((gh * gw, 1), s))
    grid = np.concatenate(grids).astype(np.float32)
    step = np.concatenate(steps).astype(np.float32)
    grid.setflags(write=False)
    step.setflags(write=False)
    return grid, step


def decode_yolox(
    out: FloatArray,
    conf: float,
    classes: IntArray,
    nc: int,
    *,
    in_h: int,
    in_w: int,
    strides: Sequence[int],
) -> Candidates:
    """YOLOX raw grid ``[1, N, 5+nc]`` (decoded here with the strides)."""
    _check(out, 5, 2, nc, "yolox")
    grid, step = yolox_grid(in_h, in_w, tuple(strides))
    if out.shape[1] != grid.shape[0]:
        raise ModelError(
            f"yolox head: {out.shape[1]} anchors, but strides {list(strides)} at "
            f"{in_w}x{in_h} give {grid.shape[0]}"
        )
    p = out[0]
    found = _objectness_scored(p, conf, classes)
    if found is None:
        return empty()
    rows, scores, ids = found
    raw = p[rows, :4]
    xywh = np.empty_like(raw)
    xywh[:, :2] = (raw[:, :2] + grid[rows]) * step[rows]
    xywh[:, 2:] = np.exp(raw[:, 2:]) * step[rows]
    return Candidates(_cxcywh_to_xyxy(xywh), scores, ids)
