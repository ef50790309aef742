"""`sard dataset stats`: counts and box sizes in pixels at the detector's input size."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from data_support import SHARED

from sard.cli.main import main
from sard.dataset import dataset_stats
from sard.errors import InputError


def _folder(root: Path) -> Path:
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    for name, (w, h) in {"a.jpg": (1280, 720), "b.png": (640, 512), "c.jpg": (320, 320)}.items():
        cv2.imwrite(str(root / "images" / name), np.zeros((h, w, 3), np.uint8))
    # a: 64x36 px at 1280 → 32x18 at 640 (sqrt 24); 12.8x7.2 px → 6.4x3.6 (sqrt 4.8)
    (root / "labels" / "a.txt").write_text("0 0.5 0.5 0.05 0.05\n1 0.1 0.1 0.01 0.01\n")
    # b: 320x256 px at 640 → unchanged (sqrt 286): a large box
    (root / "labels" / "b.txt").write_text("0 0.5 0.5 0.5 0.5\n")
    (root / "classes.txt").write_text("person\nboat\n")
    (root / "splits").mkdir()
    (root / "splits" / "ab.txt").write_text("images/a.jpg\n./images/b.png\n")
    return root


def test_stats_sizes_at_input(tmp_path: Path) -> None:
    s = dataset_stats(_folder(tmp_path / "d"), imgsz=640)
    assert (s.images, s.empty_images, s.boxes) == (3, 1, 3)
    assert s.per_class == {"person": 2, "boat": 1}
    assert s.size_histogram == {"0-8": 1, "8-16": 0, "16-32": 1, "32-64": 0, "64-128": 0, "128+": 1}
    assert s.coco_small_medium_large == (2, 0, 1)
    assert s.median_w == pytest.approx(32.0)
    twice = dataset_stats(tmp_path / "d", imgsz=1280)
    assert twice.size_histogram["8-16"] == 1  # the 4.8 px box doubles to 9.6 px


def test_stats_split_list_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = _folder(tmp_path / "d")
    assert (
        main(["dataset", "stats", str(d), "--split", str(d / "splits" / "ab.txt"), "--json"]) == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert (out["images"], out["boxes"], out["empty_images"]) == (2, 3, 0)
    (d / "splits" / "bad.txt").write_text("images/a.jpg\nimages/zzz.jpg\n")
    with pytest.raises(InputError, match=r"bad\.txt:2: no image"):
        dataset_stats(d, split_list=d / "splits" / "bad.txt")
    (d / "labels" / "a.txt").write_text("0 0.5 0.5 0.05\n")
    assert main(["dataset", "stats", str(d)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "a.txt:1: expected 'cls cx cy w h'" in err[0]
    assert main(["dataset", "stats", str(tmp_path / "missing")]) == 2


@pytest.mark.skipif(not (SHARED / "data/aerial/hit-uav").is_dir(), reason="../shared/data absent")
def test_hit_uav_eval_people_are_tiny_at_640() -> None:
    hit = SHARED / "data/aerial/hit-uav"
    s = dataset_stats(hit, split_list=hit / "splits/eval.txt", imgsz=640)
    assert (s.images, s.boxes) == (682, 3081)
    assert s.median_w is not None
    assert s.median_w < 16
