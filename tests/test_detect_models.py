"""The real detectors from ../shared/models on the paper's frames (skip when absent)."""

from __future__ import annotations

import os
import shutil
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from sard.detect.detector import Detector, Settings
from sard.errors import ModelError

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
IMAGES = SHARED / "data" / "images"


def _model(name: str | None = None) -> Path:
    if name is None:
        env = os.environ.get("SARD_MODEL")
        path = Path(env) if env else SHARED / "models" / "yolox_nano_coco_dyn.onnx"
    else:
        path = SHARED / "models" / name
    if not path.is_file():
        pytest.skip(f"no detector model at {path} (set SARD_MODEL or mount ../shared)")
    return path


def _panel(n: int) -> np.ndarray:
    path = IMAGES / f"panel{n}.png"
    if not path.is_file():
        pytest.skip(f"{path} absent")
    return np.asarray(cv2.imread(str(path), cv2.IMREAD_COLOR), np.uint8)


@pytest.fixture(scope="module")
def yolox() -> Detector:
    return Detector.load(_model(), threads=2, settings=Settings(tiling="off"))


@pytest.mark.parametrize("name", ["yolox_nano_coco_dyn.onnx", "yolo11n_coco_dyn.onnx"])
def test_both_heads_find_the_person_in_panel1(name: str) -> None:
    det = Detector.load(_model(name), settings=Settings(tiling="off"))
    result = det.detect(_panel(1))
    # The standing person near (246, 135) in panel1 (15 m oblique), seen by both models.
    best = max(result.detections, key=lambda d: d.score)
    cx, cy = best.centre
    assert abs(cx - 246) < 10 and abs(cy - 132) < 12
    assert best.score > 0.3
    assert all(0 <= d.box[0] < d.box[2] <= 328 and 0 <= d.box[1] < d.box[3] <= 259
               for d in result.detections)  # fmt: skip


def test_tiling_runs_more_passes_and_keeps_the_person(yolox: Detector) -> None:
    frame = _panel(1)
    tiled = yolox.detect(frame, tiling="2x2")
    assert tiled.tiles == 5 and tiled.plan.grid == "2x2"
    assert any(abs(d.centre[0] - 246) < 10 for d in tiled.detections)
    auto = yolox.detect(frame, alt_m=15, hfov_deg=76, tiling="auto")
    assert auto.plan.reason == "auto-one-pass" and auto.tiles == 1


def test_detect_is_thread_safe(yolox: Detector) -> None:
    frames = [_panel(n) for n in (1, 3)]
    expected = [[d.box for d in yolox.detect(f)] for f in frames]
    got: dict[int, list[list[tuple[float, float, float, float]]]] = {}

    def work(i: int) -> None:
        got[i] = [[d.box for d in yolox.detect(frames[(i + k) % 2])] for k in range(4)]

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i, runs in got.items():
        for k, boxes in enumerate(runs):
            assert np.allclose(boxes, expected[(i + k) % 2])


def test_grey_and_bgra_frames_are_accepted(yolox: Detector) -> None:
    frame = _panel(1)
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    assert yolox.detect(np.asarray(grey, np.uint8)).width == 328
    bgra = cv2.cvtColor(frame, cv2.COLOR_BGR2BGRA)
    assert len(yolox.detect(np.asarray(bgra, np.uint8))) == len(yolox.detect(frame))


def test_truncated_model_is_refused(tmp_path: Path) -> None:
    src = _model("yolox_nano_coco_dyn.onnx")
    cut = tmp_path / "yolox_nano_coco_dyn.onnx"
    cut.write_bytes(src.read_bytes()[:1_000_000])
    with pytest.raises(ModelError, match="cannot load"):
        Detector.load(cut)


def test_renamed_shared_model_is_still_known_by_hash(tmp_path: Path) -> None:
    copy = tmp_path / "any-name.onnx"
    shutil.copyfile(_model("yolox_nano_coco_dyn.onnx"), copy)
    assert Detector.load(copy, input_size=416).manifest_source == "built-in"


def test_input_size_refused_by_stride() -> None:
    with pytest.raises(ModelError, match="multiple of 32"):
        Detector.load(_model("yolox_nano_coco_dyn.onnx"), input_size=650)


def _iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - w * h
    return w * h / union


@pytest.mark.parametrize("name", ["yolox_nano_coco_dyn.onnx", "yolo11n_coco_dyn.onnx"])
def test_rect_letterbox_finds_the_same_people(name: str) -> None:
    """Both heads at 640 on panel1 (328x259): the frame's aspect (a 640x512 input) gives the
    same boxes as the 640x640 square, at the same scale."""
    panel = _panel(1)
    square = Detector.load(_model(name), settings=Settings(tiling="off", rect=False))
    rect = Detector.load(_model(name), settings=Settings(tiling="off", rect=True))
    assert rect.free_aspect and rect.input_shape(328, 259) == (640, 512)
    assert rect.input_shape(1920, 1080) == (640, 384)
    assert square.input_shape(328, 259) == (640, 640)
    a, b = square.detect(panel), rect.detect(panel)
    assert len(a.detections) >= 1
    for d in a.detections:
        if d.score >= 0.4:
            best = max(b.detections, key=lambda e: _iou(d.box, e.box))
            assert _iou(d.box, best.box) > 0.8 and abs(best.score - d.score) < 0.15, (d, best)
