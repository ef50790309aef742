"""The final ``[0, 2, 1]`` transpose dropped from a ``[1, N, 5+nc]`` head's graph
(`sard.detect.graph_output`): the work goes, the numbers stay."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from data_support import SHARED
from onnx import TensorProto, helper
from onnx_support import session

from sard.detect import graph_output
from sard.detect.detector import Detector, Settings
from sard.detect.synthetic import constant_head_model, tiny_manifest

YOLOX = SHARED / "models" / "yolox_nano_coco_dyn.onnx"
needs_yolox = pytest.mark.skipif(not YOLOX.is_file(), reason=f"{YOLOX} absent")


@needs_yolox
def test_yolox_without_its_last_transpose_gives_the_same_tensor_channel_first() -> None:
    model = onnx.load(str(YOLOX))
    assert graph_output.drop_final_transpose(model) is None
    blob = np.random.default_rng(0).uniform(0, 255, (1, 3, 384, 640)).astype(np.float32)
    want = session(str(YOLOX)).run(None, {"images": blob})[0]
    got = session(model).run(None, {"images": blob})[0]
    assert want.shape == (1, 5040, 85) and got.shape == (1, 85, 5040)
    np.testing.assert_array_equal(got.transpose(0, 2, 1), want)


@needs_yolox
def test_real_yolox_detector_reads_the_channel_first_output_and_finds_the_same_people(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    image = SHARED / "data" / "images" / "panel1.png"
    if not image.is_file():
        pytest.skip(f"{image} absent")
    frame = np.asarray(cv2.imread(str(image), cv2.IMREAD_COLOR), np.uint8)
    settings = Settings(tiling="2x2", conf=0.05)
    adapted = Detector.load(YOLOX, settings=settings)
    assert adapted.output_transposed
    got = adapted.detect(frame).detections
    monkeypatch.setattr(graph_output, "drop_final_transpose", lambda model: "kept for the test")
    plain = Detector.load(YOLOX, settings=settings)
    assert not plain.output_transposed
    want = plain.detect(frame).detections
    assert len(want) >= 3
    assert [(d.box, d.score, d.class_id) for d in got] == [
        (d.box, d.score, d.class_id) for d in want
    ]


@pytest.mark.parametrize("head", ["yolov5", "yolox"])
def test_synthetic_head_with_a_transposed_tail_decodes_as_without(
    tmp_path: Path, head: str
) -> None:
    n = 84 if head == "yolox" else 3  # yolox: 8x8 + 4x4 + 2x2 cells at 64 px
    rows = np.zeros((n, 7), np.float32)
    rows[:, 4] = 0.01
    rows[2] = (
        [30, 32, 12, 20, 0.9, 0.8, 0.1] if head == "yolov5" else [0.5, 0.5, 1, 1.5, 0.9, 0.8, 0.1]
    )
    found = []
    for tail in (False, True):
        path = constant_head_model(tmp_path / f"{head}{tail}.onnx", rows, head=head,
                                   manifest=tiny_manifest(head), transpose_tail=tail)  # fmt: skip
        det = Detector.load(path, settings=Settings(tiling="off"))
        assert det.output_transposed is tail
        found.append([(d.box, d.score) for d in det.detect(np.zeros((64, 64, 3), np.uint8))])
    assert found[0] and found[0] == found[1]


def _graph(nodes: list[onnx.NodeProto], outputs: list[str]) -> onnx.ModelProto:
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 4, 6])
    outs = [helper.make_tensor_value_info(o, TensorProto.FLOAT, None) for o in outputs]
    return helper.make_model(helper.make_graph(nodes, "g", [x], outs))


@pytest.mark.parametrize(
    ("nodes", "outputs", "why"),
    [
        ([helper.make_node("Identity", ["x"], ["y"])], ["y"], "not made by a Transpose"),
        ([helper.make_node("Transpose", ["x"], ["y"], perm=[1, 0, 2])], ["y"], "perm"),
        ([helper.make_node("Transpose", ["x"], ["y"], perm=[0, 2, 1]),
          helper.make_node("Relu", ["y"], ["z"])], ["y", "z"], "used elsewhere"),
        ([helper.make_node("Identity", ["x"], ["s"]),
          helper.make_node("Transpose", ["s"], ["y"], perm=[0, 2, 1])], ["y", "s"],
         "used elsewhere"),
    ],
    ids=["no-transpose", "other-perm", "output-consumed", "source-is-an-output"],
)  # fmt: skip
def test_graphs_it_must_not_touch_are_left_as_they_were(
    nodes: list[onnx.NodeProto], outputs: list[str], why: str
) -> None:
    model = _graph(nodes, outputs)
    before = model.SerializeToString()
    reason = graph_output.drop_final_transpose(model)
    assert reason is not None and why in reason
    assert model.SerializeToString() == before


def test_a_graph_that_ends_in_the_transpose_loses_it() -> None:
    nodes = [helper.make_node("Identity", ["x"], ["s"]),
             helper.make_node("Transpose", ["s"], ["y"], perm=[0, 2, 1])]  # fmt: skip
    model = _graph(nodes, ["y"])
    assert graph_output.drop_final_transpose(model) is None
    assert [n.op_type for n in model.graph.node] == ["Identity"]
    assert [o.name for o in model.graph.output] == ["s"]
    x = np.arange(24, dtype=np.float32).reshape(1, 4, 6)
    np.testing.assert_array_equal(session(model).run(None, {"x": x})[0], x)
