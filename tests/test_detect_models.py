"""Real detector graphs end to end: sard's detector (tiling, threads, frame formats, letterbox,
refusals) on the project's own RGB model and rendered frames, and the COCO models of ../shared
on the paper's frames (those skip without ../shared: their subject is a third-party model)."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from data_support import shared_file
from model_support import bundled_model

from sard.detect.detector import Detector, Settings
from sard.errors import ModelError
from sard.track import iou
from sitl.demo import scenario_path
from sitl.scene import RenderedFrame, SceneRenderer, load_scene

Box = tuple[float, float, float, float]


def _coco(name: str) -> Path:
    return shared_file(f"models/{name}")


def _panel(n: int) -> np.ndarray:
    path = shared_file(f"data/images/panel{n}.png")
    return np.asarray(cv2.imread(str(path), cv2.IMREAD_COLOR), np.uint8)


@pytest.fixture(scope="module")
def scene() -> list[RenderedFrame]:
    """The demo scene at 640×360: hovering at 15 m (t = 10 s) and 2 s later."""
    renderer = SceneRenderer(load_scene(scenario_path("demo")), width=640, height=360)
    return [renderer.render(t) for t in (10.0, 12.0)]


@pytest.fixture(scope="module")
def rgb() -> Detector:
    return Detector.load(bundled_model("rgb"), threads=2, settings=Settings(tiling="off"))


def _person(frame: RenderedFrame) -> Box:
    (person,) = frame.persons
    assert person.box is not None
    return person.box


def test_tiling_runs_more_passes_and_keeps_the_person(
    rgb: Detector, scene: list[RenderedFrame]
) -> None:
    frame, truth = scene[0].image, _person(scene[0])
    tiled = rgb.detect(frame, tiling="2x2")
    assert tiled.tiles == 5 and tiled.plan.grid == "2x2"
    assert any(iou(d.box, truth) > 0.5 for d in tiled.detections)
    auto = rgb.detect(frame, alt_m=15, hfov_deg=76, tiling="auto")
    assert auto.plan.reason == "auto-one-pass" and auto.tiles == 1


def test_detect_is_thread_safe(rgb: Detector, scene: list[RenderedFrame]) -> None:
    frames = [f.image for f in scene]
    expected = [[d.box for d in rgb.detect(f)] for f in frames]
    assert all(expected)  # the person in both
    got: dict[int, list[list[Box]]] = {}

    def work(i: int) -> None:
        got[i] = [[d.box for d in rgb.detect(frames[(i + k) % 2])] for k in range(4)]

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(got) == [0, 1]
    for i, runs in got.items():
        for k, boxes in enumerate(runs):
            assert np.allclose(boxes, expected[(i + k) % 2])


def test_grey_and_bgra_frames_are_accepted(rgb: Detector, scene: list[RenderedFrame]) -> None:
    frame = scene[0].image
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    assert rgb.detect(np.asarray(grey, np.uint8)).width == 640
    bgra = cv2.cvtColor(frame, cv2.COLOR_BGR2BGRA)
    assert len(rgb.detect(np.asarray(bgra, np.uint8))) == len(rgb.detect(frame)) == 1


def test_truncated_model_is_refused(tmp_path: Path) -> None:
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(bundled_model("rgb").read_bytes()[:1_000_000])
    with pytest.raises(ModelError, match="cannot load"):
        Detector.load(cut)


def test_input_size_refused_by_stride() -> None:
    with pytest.raises(ModelError, match="multiple of 32"):
        Detector.load(bundled_model("rgb"), input_size=650)


def test_rect_letterbox_finds_the_same_people(scene: list[RenderedFrame]) -> None:
    """At 640, the frame's aspect (a 640×384 input for 640×360) gives the same boxes as the
    640×640 square, at the same scale."""
    frame = scene[0].image
    load = bundled_model("rgb")
    square = Detector.load(load, input_size=640, settings=Settings(tiling="off", rect=False))
    rect = Detector.load(load, input_size=640, settings=Settings(tiling="off", rect=True))
    assert rect.free_aspect and rect.input_shape(328, 259) == (640, 512)
    assert rect.input_shape(640, 360) == (640, 384)
    assert square.input_shape(640, 360) == (640, 640)
    a, b = square.detect(frame), rect.detect(frame)
    assert len(a.detections) >= 1
    for d in a.detections:
        best = max(b.detections, key=lambda e: iou(d.box, e.box))
        assert iou(d.box, best.box) > 0.8 and abs(best.score - d.score) < 0.15, (d, best)


# --- the COCO models of ../shared (third-party weights) ------------------------------------


@pytest.mark.parametrize("name", ["yolox_nano_coco_dyn.onnx", "yolo11n_coco_dyn.onnx"])
def test_both_coco_heads_find_the_person_in_panel1(name: str) -> None:
    det = Detector.load(_coco(name), settings=Settings(tiling="off"))
    result = det.detect(_panel(1))
    # The standing person near (246, 135) in panel1 (15 m oblique), seen by both models.
    best = max(result.detections, key=lambda d: d.score)
    cx, cy = best.centre
    assert abs(cx - 246) < 10 and abs(cy - 132) < 12
    assert best.score > 0.3
    assert all(0 <= d.box[0] < d.box[2] <= 328 and 0 <= d.box[1] < d.box[3] <= 259
               for d in result.detections)  # fmt: skip


def test_renamed_shared_model_is_still_known_by_hash(tmp_path: Path) -> None:
    copy = tmp_path / "any-name.onnx"
    shutil.copyfile(_coco("yolox_nano_coco_dyn.onnx"), copy)
    assert Detector.load(copy, input_size=416).manifest_source == "built-in"
