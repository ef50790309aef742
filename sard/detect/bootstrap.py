"""How sure an eval number is: bootstrap intervals for mAP, precision and recall.

The eval splits sard is measured on are small (76 SeaDronesSee frames, 682 HIT-UAV frames), and
two models a couple of points apart may differ by the luck of the split alone. Resampling the
*images* with replacement (the unit the split was drawn in; boxes in one frame are not
independent) and re-scoring gives a percentile interval; resampling both models with the same
draws gives a paired interval for their difference, which is much tighter than two separate
intervals because both models face the same hard frames.

Re-scoring is cheap because COCO's matching is per image: a detection's true/false verdict at
an IoU threshold does not depend on the other images, so faster-coco-eval's matches are taken
once per threshold and each resample only pools, sorts and integrates (COCO's 101-point
interpolated AP: the same ``AP_50`` and ``AP_all`` faster-coco-eval reports; tests check it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

RECALL_POINTS = np.linspace(0.0, 1.0, 101)
"""COCO's recall thresholds for interpolated AP."""

IOU_THRESHOLDS = np.linspace(0.5, 0.95, 10)
"""COCO's IoU thresholds; row 0 (0.5) is the one mAP@0.5, precision and recall use."""

LEVEL = 0.95
"""Coverage of the reported percentile intervals."""


@dataclass(frozen=True, slots=True)
class ImageMatches:
    """One image's detections (any order), COCO's verdicts on them, and its person count."""

    scores: NDArray[np.float64]
    tp: NDArray[np.bool_]
    """Shape (thresholds, detections): true at each of `IOU_THRESHOLDS` (or just row 0.5)."""
    instances: int
    image: str = ""
    """Which image (its path), so two models' matches can be checked to pair up."""


@dataclass(frozen=True, slots=True)
class Interval:
    """A statistic on the whole split and its bootstrap percentile interval."""

    value: float
    low: float
    high: float


@dataclass(frozen=True, slots=True)
class Bootstrap:
    """Intervals for one model: mAP@0.5, mAP@0.5:0.95, precision / recall at the threshold."""

    resamples: int
    map50: Interval
    map50_95: Interval
    precision: Interval
    recall: Interval


@dataclass(frozen=True, slots=True)
class Paired:
    """model A − model B on the same resamples; ``a_better`` is the share of resamples A won."""

    resamples: int
    map50: Interval
    map50_95: Interval
    a_better: float
    """Share of resamples in which A's mAP@0.5 was higher."""


def average_precision(scores: NDArray[np.float64], tp: NDArray[np.bool_], instances: int) -> float:
    """COCO's AP at one IoU threshold: the precision envelope read at 101 recall points."""
    if instances == 0:
        return float("nan")
    if scores.size == 0:
        return 0.0
    order = np.argsort(-scores, kind="mergesort")
    hits = tp[order]
    tps = np.cumsum(hits, dtype=np.float64)
    fps = np.cumsum(~hits, dtype=np.float64)
    recall = tps / instances
    precision = tps / (tps + fps + np.spacing(1))
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    at = np.searchsorted(recall, RECALL_POINTS, side="left")
    reached = at < envelope.size
    return float(envelope[at[reached]].sum() / RECALL_POINTS.size)


def precision_recall(
    scores: NDArray[np.float64], hits: NDArray[np.bool_], instances: int, conf: float
) -> tuple[float, float]:
    """Precision and recall of the detections scoring at least ``conf`` (``hits``: their
    verdicts at IoU 0.5; ``instances``: the persons there are)."""
    above = scores >= conf
    tp = int(np.count_nonzero(hits & above))
    shown = int(np.count_nonzero(above))
    return (tp / shown if shown else 0.0, tp / instances if instances else 0.0)


def f_beta(precision: float, recall: float, beta: float = 1.0) -> float:
    """The F score; ``beta`` 2 weighs recall four times precision (`sard.detect.tune`)."""
    b2 = beta * beta
    denom = b2 * precision + recall
    return (1 + b2) * precision * recall / denom if denom else 0.0


def at_thresholds(
    images: Sequence[ImageMatches], confs: Sequence[float]
) -> list[tuple[float, float, float]]:
    """(conf, precision, recall) for each threshold, from one run's matches: a threshold sweep
    that costs no inference."""
    if not images:
        return [(conf, 0.0, 0.0) for conf in confs]
    pool = _Pool(images)
    scores, tp, instances = pool.take(np.arange(pool.size))
    return [(conf, *precision_recall(scores, tp[0], instances, conf)) for conf in confs]


class _Pool:
    """The images' matches as flat arrays, so a resample is one fancy index."""

    def __init__(self, images: Sequence[ImageMatches]) -> None:
        if not images:
            raise ValueError("no images to resample")
        self.size = len(images)
        self.counts = np.array([m.scores.size for m in images], dtype=np.int64)
        self.starts = np.concatenate(([0], np.cumsum(self.counts)[:-1]))
        self.scores = np.concatenate([m.scores for m in images]).astype(np.float64)
        self.tp = np.concatenate([np.atleast_2d(m.tp) for m in images], axis=1).astype(bool)
        self.instances = np.array([m.instances for m in images], dtype=np.int64)

    def take(self, draw: NDArray[np.int64]) -> tuple[NDArray[np.float64], NDArray[np.bool_], int]:
        counts = self.counts[draw]
        total = int(counts.sum())
        offsets = np.repeat(self.starts[draw] - np.cumsum(counts) + counts, counts)
        index = offsets + np.arange(total)
        return self.scores[index], self.tp[:, index], int(self.instances[draw].sum())

    def stats(self, draw: NDArray[np.int64], conf: float) -> tuple[float, float, float, float]:
        """mAP@0.5, mAP@0.5:0.95 (NaN without every threshold's verdicts), precision, recall."""
        scores, tp, instances = self.take(draw)
        precision, recall = precision_recall(scores, tp[0], instances, conf)
        aps = [average_precision(scores, row, instances) for row in tp]
        strict = float(np.mean(aps)) if len(aps) == IOU_THRESHOLDS.size else float("nan")
        return aps[0], strict, precision, recall


def _draws(size: int, resamples: int, seed: int) -> NDArray[np.int64]:
    if resamples < 1:
        raise ValueError(f"resamples must be at least 1, got {resamples}")
    rng = np.random.default_rng(seed)
    return rng.integers(0, size, size=(resamples, size), dtype=np.int64)


def _interval(value: float, samples: NDArray[np.float64]) -> Interval:
    tail = (1.0 - LEVEL) / 2 * 100
    finite = samples[np.isfinite(samples)]
    if finite.size == 0:
        return Interval(value, float("nan"), float("nan"))
    low, high = np.percentile(finite, [tail, 100 - tail])
    return Interval(value, float(low), float(high))


def bootstrap(
    images: Sequence[ImageMatches], conf: float, *, resamples: int = 1000, seed: int = 0
) -> Bootstrap:
    """Percentile intervals over ``resamples`` draws of the images with replacement."""
    pool = _Pool(images)
    whole = pool.stats(np.arange(pool.size, dtype=np.int64), conf)
    runs = np.array([pool.stats(d, conf) for d in _draws(pool.size, resamples, seed)])
    return Bootstrap(resamples, *(_interval(whole[i], runs[:, i]) for i in range(4)))


def paired(
    a: Sequence[ImageMatches],
    b: Sequence[ImageMatches],
    *,
    resamples: int = 1000,
    seed: int = 0,
) -> Paired:
    """mAP@0.5 and mAP@0.5:0.95 of A minus B, both scored on the same draws of the images."""
    if len(a) != len(b):
        raise ValueError(f"the two runs were scored on other images: {len(a)} and {len(b)} images")
    if [m.image for m in a] != [m.image for m in b]:
        raise ValueError("the two runs were scored on other images")
    pa, pb = _Pool(a), _Pool(b)
    every = np.arange(pa.size, dtype=np.int64)

    def delta(draw: NDArray[np.int64]) -> tuple[float, float]:
        a_stats, b_stats = pa.stats(draw, 0.0), pb.stats(draw, 0.0)
        return a_stats[0] - b_stats[0], a_stats[1] - b_stats[1]

    whole = delta(every)
    deltas = np.array([delta(d) for d in _draws(pa.size, resamples, seed)])
    finite = deltas[np.isfinite(deltas[:, 0]), 0]
    better = float(np.count_nonzero(finite > 0) / finite.size) if finite.size else float("nan")
    return Paired(
        resamples, _interval(whole[0], deltas[:, 0]), _interval(whole[1], deltas[:, 1]), better
    )
