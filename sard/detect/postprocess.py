"""Non-max suppression, cross-tile merging and the public ``Detection`` record."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sard.detect.heads import Candidates, FloatArray, empty


@dataclass(frozen=True, slots=True)
class Detection:
    """One detected person: ``box`` = (x1, y1, x2, y2) in source-frame pixels."""

    box: tuple[float, float, float, float]
    score: float
    class_id: int

    @property
    def centre(self) -> tuple[float, float]:
        """Box centre in source pixels (what geolocation projects)."""
        return (self.box[0] + self.box[2]) / 2, (self.box[1] + self.box[3]) / 2


def nms(c: Candidates, iou: float, max_det: int) -> Candidates:
    """Class-aware NMS with OpenCV, keeping at most ``max_det`` boxes, best first."""
    if len(c) == 0:
        return c
    xywh = c.boxes.copy()
    xywh[:, 2:] -= xywh[:, :2]
    keep = cv2.dnn.NMSBoxesBatched(xywh.tolist(), c.scores.tolist(), c.class_ids.tolist(), 0.0, iou)
    idx = np.asarray(keep, dtype=np.int64).reshape(-1)[:max_det]
    return Candidates(c.boxes[idx], c.scores[idx], c.class_ids[idx])


def concat(parts: list[Candidates]) -> Candidates:
    parts = [p for p in parts if len(p)]
    if not parts:
        return empty()
    if len(parts) == 1:
        return parts[0]
    return Candidates(
        np.concatenate([p.boxes for p in parts]),
        np.concatenate([p.scores for p in parts]),
        np.concatenate([p.class_ids for p in parts]),
    )


def _ios(box: FloatArray, others: FloatArray) -> FloatArray:
    """Intersection over the smaller area, of one box against many."""
    w = np.clip(np.minimum(box[2], others[:, 2]) - np.maximum(box[0], others[:, 0]), 0, None)
    h = np.clip(np.minimum(box[3], others[:, 3]) - np.maximum(box[1], others[:, 1]), 0, None)
    inter = w * h
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (others[:, 2] - others[:, 0]) * (others[:, 3] - others[:, 1])
    return np.asarray(inter / np.maximum(np.minimum(area, areas), 1e-9), dtype=np.float32)


def nmm(c: Candidates, threshold: float, max_det: int, peer_ratio: float = 0.5) -> Candidates:
    """Greedy non-max *merging* (after SAHI's GREEDYNMM) for results from several tiles.

    Taking boxes best first, every other box of the same class whose intersection over the
    smaller box reaches ``threshold`` is removed. If its score is at least ``peer_ratio`` of the
    best box's score, it is a *peer*, and the best box grows to the union with it. This joins a
    person cut in two by a tile border. Weaker overlapping boxes are only suppressed: merging
    them too would let one confident box swallow the low-score clutter around it, which cost
    YOLOX-nano 0.49 → 0.16 mAP@0.5 with 2×2 tiles at the evaluation threshold of 0.001.
    """
    if len(c) == 0:
        return c
    order = np.argsort(-c.scores, kind="stable")
    boxes, scores, ids = c.boxes[order].copy(), c.scores[order], c.class_ids[order]
    alive = np.ones(len(order), dtype=bool)
    out_boxes, out_scores, out_ids = [], [], []
    for i in range(len(order)):
        if not alive[i]:
            continue
        alive[i] = False
        rest = np.flatnonzero(alive & (ids == ids[i]))
        box = boxes[i]
        if rest.size:
            hit = rest[_ios(box, boxes[rest]) >= threshold]
            peers = hit[scores[hit] >= peer_ratio * scores[i]]
            if peers.size:
                group = boxes[np.concatenate(([i], peers))]
                box = np.concatenate((group[:, :2].min(axis=0), group[:, 2:].max(axis=0)))
            alive[hit] = False
        out_boxes.append(box)
        out_scores.append(scores[i])
        out_ids.append(ids[i])
        if len(out_boxes) >= max_det:
            break
    return Candidates(
        np.asarray(out_boxes, np.float32).reshape(-1, 4),
        np.asarray(out_scores, np.float32),
        np.asarray(out_ids, np.int64),
    )


def clip(c: Candidates, width: int, height: int) -> Candidates:
    """Clip boxes to the frame and drop the ones left empty."""
    if len(c) == 0:
        return c
    b = c.boxes
    b[:, 0] = np.clip(b[:, 0], 0, width)
    b[:, 2] = np.clip(b[:, 2], 0, width)
    b[:, 1] = np.clip(b[:, 1], 0, height)
    b[:, 3] = np.clip(b[:, 3], 0, height)
    ok = (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])
    if ok.all():
        return c
    return Candidates(b[ok], c.scores[ok], c.class_ids[ok])


def to_detections(c: Candidates) -> list[Detection]:
    return [
        Detection((float(b[0]), float(b[1]), float(b[2]), float(b[3])), float(s), int(k))
        for b, s, k in zip(c.boxes.tolist(), c.scores.tolist(), c.class_ids.tolist(), strict=True)
    ]
