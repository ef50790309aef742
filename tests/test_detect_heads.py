"""Head decoders (ultralytics, yolov5 via a real tiny ONNX graph, yolox grid) and the letterbox."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sard.detect.detector import Detector, Settings
from sard.detect.heads import decode_ultralytics, decode_yolox, yolox_grid
from sard.detect.manifest import Manifest
from sard.detect.preprocess import Letterboxer, fit
from sard.detect.synthetic import constant_head_model, tiny_manifest
from sard.errors import ModelError

PERSON = np.asarray([0], np.int64)


def _yolov5_detector(tmp_path: Path, rows: list[list[float]], rect: bool = False) -> Detector:
    """A graph whose output is ``rows`` whatever the input: rows are in input pixels of the
    square 64x64 letterbox unless ``rect`` (then of the frame-aspect input)."""
    model = constant_head_model(tmp_path / "v5.onnx", rows, manifest=tiny_manifest())
    return Detector.load(model, settings=Settings(tiling="off", rect=rect))


def test_yolov5_graph_end_to_end_maps_boxes_to_source(tmp_path: Path) -> None:
    rows = [
        [32, 32, 16, 16, 0.9, 0.8, 0.1],  # person, score 0.72
        [10, 10, 4, 4, 0.9, 0.05, 0.95],  # a car: not a person
        [50, 50, 8, 8, 0.1, 0.9, 0.0],  # person at score 0.09 < conf
    ]
    det = _yolov5_detector(tmp_path, rows)
    frame = np.zeros((64, 128, 3), np.uint8)  # 128 wide: scale 0.5, 16 px pad top and bottom
    result = det.detect(frame)
    assert len(result) == 1
    d = result.detections[0]
    assert d.class_id == 0
    assert d.score == pytest.approx(0.72, abs=1e-6)
    assert d.box == pytest.approx((48.0, 16.0, 80.0, 48.0))
    assert result.tiles == 1


def test_rect_input_maps_the_same_person_to_the_same_source_box(tmp_path: Path) -> None:
    """128x64 frame, rect: a 64x32 input without padding; the person of the square test sits
    16 px higher there (no 16 px pad) and lands on the same source box."""
    det = _yolov5_detector(tmp_path, [[32, 16, 16, 16, 0.9, 0.8, 0.1]], rect=True)
    assert det.input_shape(128, 64) == (64, 32)
    (d,) = det.detect(np.zeros((64, 128, 3), np.uint8)).detections
    assert d.box == pytest.approx((48.0, 16.0, 80.0, 48.0))


def test_yolov5_nms_and_detection_cap(tmp_path: Path) -> None:
    rows = [[20 + i * 0.5, 20, 10, 10, 0.9, 0.9 - i * 0.01, 0.0] for i in range(5)]
    rows += [[50, 50, 6, 6, 0.8, 0.8, 0.0]]
    det = _yolov5_detector(tmp_path, rows)
    result = det.detect(np.zeros((64, 64, 3), np.uint8))
    assert len(result) == 2  # the five overlapping boxes collapse to one
    assert result.detections[0].score > result.detections[1].score


def test_output_that_does_not_fit_the_classes_fails_at_load(tmp_path: Path) -> None:
    model = constant_head_model(tmp_path / "bad.onnx", [[1, 2, 3, 4, 5, 6, 7, 8]],
                                manifest=tiny_manifest())  # fmt: skip
    with pytest.raises(ModelError, match="does not fit 2 classes"):
        Detector.load(model)


def test_input_size_not_a_multiple_of_the_stride_is_refused(tmp_path: Path) -> None:
    model = constant_head_model(tmp_path / "m.onnx", [[1, 2, 3, 4, 0.5, 0.5, 0.5]],
                                manifest=tiny_manifest())  # fmt: skip
    with pytest.raises(ModelError, match="multiple of 32"):
        Detector.load(model, input_size=100)


def test_ultralytics_decoder_reads_columns() -> None:
    out = np.zeros((1, 6, 3), np.float32)
    out[0, :, 0] = [100, 50, 20, 40, 0.9, 0.0]  # person
    out[0, :, 1] = [10, 10, 5, 5, 0.1, 0.95]  # car
    out[0, :, 2] = [30, 30, 10, 10, 0.3, 0.0]  # person
    c = decode_ultralytics(out, 0.25, PERSON, 2)
    assert len(c) == 2
    assert c.boxes[0].tolist() == [90, 30, 110, 70]
    assert c.scores.tolist() == pytest.approx([0.9, 0.3])


def test_yolox_decoder_uses_grid_and_stride() -> None:
    grid, _ = yolox_grid(64, 64, (8, 16, 32))
    out = np.zeros((1, grid.shape[0], 7), np.float32)
    idx = 64 + 2 * 4 + 3  # level stride 16 (after 8x8 cells at stride 8): cell x=3, y=2
    out[0, idx] = [0.5, 0.25, np.log(2.0), 0.0, 0.8, 0.9, 0.1]
    c = decode_yolox(out, 0.25, PERSON, 2, in_h=64, in_w=64, strides=(8, 16, 32))
    assert len(c) == 1
    cx, cy, w, h = 3.5 * 16, 2.25 * 16, 32.0, 16.0
    assert c.boxes[0].tolist() == pytest.approx([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
    assert c.scores[0] == pytest.approx(0.72)


def test_yolox_decoder_rejects_wrong_anchor_count() -> None:
    with pytest.raises(ModelError, match="anchors"):
        decode_yolox(np.zeros((1, 10, 7), np.float32), 0.25, PERSON, 2, in_h=64, in_w=64,
                     strides=(8, 16, 32))  # fmt: skip


@given(
    w=st.integers(16, 2000), h=st.integers(16, 2000),
    x=st.floats(0, 1), y=st.floats(0, 1), centred=st.booleans(),
)  # fmt: skip
def test_letterbox_geometry_round_trips(w: int, h: int, x: float, y: float, centred: bool) -> None:
    scale, rw, rh, px, py = fit(w, h, 640, 640, centred)
    assert rw <= 640 and rh <= 640 and (rw == 640 or rh == 640)
    manifest = Manifest(head="yolox", letterbox="center" if centred else "top-left")
    lb = Letterboxer(manifest, 640, 640)
    _, geom = lb(np.zeros((h, w, 3), np.uint8))
    sx, sy = x * w, y * h
    box = np.asarray([[sx * scale + px, sy * scale + py] * 2], np.float32)
    back = geom.to_source(box)
    assert back[0, 0] == pytest.approx(sx, abs=1e-2 * max(1.0, sx))
    assert back[0, 1] == pytest.approx(sy, abs=1e-2 * max(1.0, sy))


def test_letterbox_fills_pad_and_channels() -> None:
    manifest = Manifest(head="ultralytics", channel_order="rgb", scale="div255",
                        letterbox="center", pad_value=114)  # fmt: skip
    lb = Letterboxer(manifest, 64, 64)
    frame = np.zeros((32, 64, 3), np.uint8)
    frame[..., 0] = 255  # blue in BGR
    blob, geom = lb(frame)
    assert (geom.pad_x, geom.pad_y, geom.scale) == (0, 16, 1.0)
    assert blob[0, :, 0, 0] == pytest.approx([114 / 255] * 3)
    assert blob[0, :, 20, 10] == pytest.approx([0.0, 0.0, 1.0])  # RGB: blue is last
    raw = Letterboxer(Manifest(head="yolox", channel_order="bgr", scale="raw"), 64, 64)
    blob2, _ = raw(frame)
    assert blob2[0, :, 20, 10].tolist() == [255.0, 0.0, 0.0]
