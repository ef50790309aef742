"""The DFL softmax moved to the last axis (`sard.detect.graph_dfl`): the same outputs from a
hand-built DFL graph and from the project's own YOLO11n, and every graph it must not touch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from sard.detect.graph_dfl import softmax_last_axis
from sard.detect.quantize import tail_nodes
from sard.detect.store import project_models

BINS, ANCHORS = 16, 50


def _dfl_graph(opset: int = 17, *, extra_reader: bool = False) -> onnx.ModelProto:
    """Ultralytics' export of the DFL decode: [1, 64, A] → [1, 4, A] box distances."""
    inits = [
        numpy_helper.from_array(np.array([1, 4, BINS, ANCHORS], np.int64), "shape4"),
        numpy_helper.from_array(np.array([1, 4, ANCHORS], np.int64), "shape3"),
        numpy_helper.from_array(np.arange(BINS, dtype=np.float32).reshape(1, BINS, 1, 1), "w"),
    ]
    nodes = [
        helper.make_node("Reshape", ["x", "shape4"], ["r"], name="reshape"),
        helper.make_node("Transpose", ["r"], ["t"], perm=[0, 2, 1, 3], name="transpose"),
        helper.make_node("Softmax", ["t"], ["p"], axis=1, name="softmax"),
        helper.make_node("Conv", ["p", "w"], ["c"], name="dfl"),
        helper.make_node("Reshape", ["c", "shape3"], ["y"], name="out"),
    ]
    outputs = [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 4, ANCHORS])]
    if extra_reader:
        nodes.append(helper.make_node("Identity", ["p"], ["probs"], name="probs"))
        probs = helper.make_tensor_value_info("probs", TensorProto.FLOAT, [1, BINS, 4, ANCHORS])
        outputs.append(probs)
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 4 * BINS, ANCHORS])
    graph = helper.make_graph(nodes, "dfl", [x], outputs, inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])


def _run(model: onnx.ModelProto, feed: dict[str, np.ndarray]) -> list[np.ndarray]:
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return [np.asarray(o) for o in sess.run(None, feed)]


def test_the_rewritten_dfl_gives_the_same_box_distances() -> None:
    model = _dfl_graph()
    x = np.random.default_rng(0).normal(0, 3, (1, 4 * BINS, ANCHORS)).astype(np.float32)
    before = _run(model, {"x": x})[0]
    assert softmax_last_axis(model) is None
    ops = [n.op_type for n in model.graph.node]
    assert "Conv" not in ops and "MatMul" in ops
    softmax = next(n for n in model.graph.node if n.op_type == "Softmax")
    assert softmax.attribute[0].i == -1
    assert {t.name for t in model.graph.initializer} == {"shape4", "shape3", "w__last_axis"}
    onnx.checker.check_model(model)
    after = _run(model, {"x": x})[0]
    # the reference, written from the definition: E[bin] of a softmax over the 16 bins
    logits = x.reshape(4, BINS, ANCHORS)
    p = np.exp(logits - logits.max(axis=1, keepdims=True))
    expected = (p / p.sum(axis=1, keepdims=True) * np.arange(BINS)[None, :, None]).sum(axis=1)
    np.testing.assert_allclose(before[0], expected, atol=1e-5)
    np.testing.assert_allclose(after, before, atol=1e-6)
    assert softmax_last_axis(model) is not None  # once only: nothing left to rewrite


@pytest.mark.parametrize(
    ("model", "why"),
    [
        (_dfl_graph(opset=12), "opset 12"),
        (_dfl_graph(extra_reader=True), "no DFL pattern"),
    ],
    ids=["opset-12-softmax-flattens", "softmax-read-elsewhere"],
)
def test_a_graph_it_must_not_touch_is_left_as_it_was(model: onnx.ModelProto, why: str) -> None:
    before = model.SerializeToString()
    reason = softmax_last_axis(model)
    assert reason is not None and why in reason
    assert model.SerializeToString() == before


@pytest.mark.parametrize("path", project_models(), ids=lambda p: p.name)
def test_the_projects_models_carry_the_last_axis_dfl(path: Path) -> None:
    """Rewritten in session 11 (the land model in session 15; outputs bit-identical on 32 real
    frames: the model cards); quantizing them keeps the DFL float, since its MatMul is in the
    tail."""
    assert path.is_file()
    model = onnx.load(str(path))
    softmax = [n for n in model.graph.node if n.op_type == "Softmax" and "dfl" in n.name]
    assert [a.i for n in softmax for a in n.attribute if a.name == "axis"] == [-1]
    assert softmax_last_axis(model) is not None  # nothing left to rewrite
    matmul = next(n.name for n in model.graph.node if n.name.endswith("__matmul"))
    assert matmul in tail_nodes(model)
    x = np.random.default_rng(1).random((1, 3, 320, 320), dtype=np.float32)
    boxes = _run(model, {"images": x})[0][0, :4]
    assert np.isfinite(boxes).all() and (boxes >= 0).all()  # centres and sizes in pixels
