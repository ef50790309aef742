"""Dataset loading (folder, data.yaml, split list) and scoring with faster-coco-eval."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from data_support import SHARED

from sard.detect.eval import Sample, evaluate, load_dataset


def _dataset(root: Path) -> Path:
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    for i in range(4):
        cv2.imwrite(str(root / "images" / f"{i}.jpg"), np.zeros((100, 200, 3), np.uint8))
        lines = ["0 0.25 0.5 0.1 0.2\n", "1 0.5 0.5 0.1 0.1\n"] if i < 3 else []
        if i == 2:
            lines.append("0 0.75 0.5 0.05 0.3\n")
        (root / "labels" / f"{i}.txt").write_text("".join(lines))
    (root / "splits").mkdir()
    (root / "splits" / "eval.txt").write_text("images/0.jpg\nimages/2.jpg\n")
    return root


def _truth(
    sample: Sample, w: int = 200, h: int = 100
) -> list[tuple[tuple[float, float, float, float], float]]:
    return [(((cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h), 0.9)
            for cx, cy, bw, bh in sample.boxes]  # fmt: skip


def test_layouts(tmp_path: Path) -> None:
    root = _dataset(tmp_path / "ds")
    assert len(load_dataset(root)) == 4
    split = load_dataset(root, "eval")
    assert [s.image.name for s in split] == ["0.jpg", "2.jpg"]
    assert [len(s.boxes) for s in split] == [1, 2]  # class 1 is not a person
    (tmp_path / "data.yaml").write_text("path: ds\ntrain: splits/eval.txt\nval: images\n")
    assert len(load_dataset(tmp_path / "data.yaml")) == 4
    assert len(load_dataset(root, limit=2)) == 2


def test_perfect_and_empty_detectors(tmp_path: Path) -> None:
    samples = load_dataset(_dataset(tmp_path / "ds"))
    truth = {s.image: _truth(s) for s in samples}
    by_shape = iter(samples)

    def perfect(frame: np.ndarray) -> list[tuple[tuple[float, float, float, float], float]]:
        return truth[next(by_shape).image]

    r = evaluate(perfect, samples, 0.25, progress=False)
    assert (r.images, r.instances, r.detections) == (4, 4, 4)
    assert r.precision == r.recall == r.f1 == 1.0
    assert r.map50 == pytest.approx(1.0) and r.map50_95 == pytest.approx(1.0)
    empty = evaluate(lambda frame: [], samples, 0.25, progress=False)
    assert (empty.precision, empty.recall, empty.map50) == (0.0, 0.0, 0.0)


def test_threshold_splits_true_and_false_positives(tmp_path: Path) -> None:
    samples = load_dataset(_dataset(tmp_path / "ds"), "eval")
    it = iter(samples)

    def half(frame: np.ndarray) -> list[tuple[tuple[float, float, float, float], float]]:
        s = next(it)
        found = [(b, 0.9) for b, _ in _truth(s)[:1]]
        return [*found, ((150.0, 10.0, 170.0, 30.0), 0.8), ((0.0, 0.0, 5.0, 5.0), 0.1)]

    r = evaluate(half, samples, 0.5, progress=False)
    assert r.detections == 4  # two true, two false above 0.5
    assert r.precision == pytest.approx(0.5) and r.recall == pytest.approx(2 / 3)


def test_shared_aerial_split_loads() -> None:
    root = SHARED / "data" / "aerial" / "seadronessee-200"
    if not root.is_dir():
        pytest.skip(f"{root} absent (../shared not mounted)")
    samples = load_dataset(root, "eval")
    assert len(samples) == 76 and all(s.image.is_file() for s in samples)
    assert sum(len(s.boxes) for s in samples) > 0


def test_a_detection_that_loses_its_person_at_iou_half_is_false(tmp_path: Path) -> None:
    """Two equal-score boxes on one person: the first (IoU 0.6) takes it at 0.5, the exact one
    is a duplicate there — though it alone would match at 0.75 (faster-coco-eval's matches of a
    full run pool the thresholds; counting from them made both true)."""
    image = tmp_path / "0.png"
    cv2.imwrite(str(image), np.zeros((120, 160, 3), np.uint8))
    samples = [Sample(image, [(0.5, 0.5, 0.25, 0.25)])]
    person = (60.0, 45.0, 100.0, 75.0)
    beside = (70.0, 45.0, 110.0, 75.0)
    r = evaluate(lambda frame: [(beside, 0.9), (person, 0.9)], samples, 0.5, progress=False)
    assert (r.detections, r.precision, r.recall) == (2, 0.5, 1.0)
    assert [m.tp[0].tolist() for m in r.matches] == [[True, False]]
