"""The DFL softmax of a YOLOv8/11 head on the last axis, where ONNX Runtime runs it fast.

Ultralytics exports the distribution focal loss decode as ``Reshape [N, 4, 16, A] →
Transpose [0, 2, 1, 3] → Softmax(axis=1) → Conv 1×1 (16 → 1, weights 0…15)``. A softmax over
a non-last axis costs ONNX Runtime a transposed pass: on the committed YOLO11n at 640 it is the
largest node after the convolutions (6.8 ms fp32, 9.4 ms int8; docs/detection.md, session 11).
The same numbers come out of ``Transpose [0, 1, 3, 2] → Softmax(axis=-1) → MatMul (16 × 1)``:
bit-identical outputs, 1.06× (fp32) and 1.09× (int8) the whole model's speed.

Applied where a model file is written (`sard.train.artefacts`, `sard model quantize`; the two
committed models once, in session 11), never at load: reading the graph at load would cost the
`onnx` import that start-up no longer pays.
A graph without the exact pattern is left as it was, with the reason.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import helper, numpy_helper

DFL_PERM = [0, 2, 1, 3]
LAST_AXIS_PERM = [0, 1, 3, 2]
MIN_OPSET = 13
"""Softmax over one axis (not the flattened trailing axes) from opset 13."""


def softmax_last_axis(model: onnx.ModelProto) -> str | None:
    """Rewrite the DFL decode of ``model`` in place (see the module doc); ``None`` on
    success, else why not (the model is then untouched)."""
    opset = next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), 0)
    if opset < MIN_OPSET:
        return f"opset {opset} < {MIN_OPSET} (its Softmax flattens the trailing axes)"
    graph = model.graph
    producer = {o: n for n in graph.node for o in n.output}
    consumers: dict[str, list[onnx.NodeProto]] = {}
    for n in graph.node:
        for i in n.input:
            consumers.setdefault(i, []).append(n)
    weights = {t.name: t for t in graph.initializer}
    found = [n for n in graph.node if n.op_type == "Softmax" and _axis(n) == 1]
    for softmax in found:
        transpose = producer.get(softmax.input[0])
        after = consumers.get(softmax.output[0], [])
        if transpose is None or transpose.op_type != "Transpose" or _perm(transpose) != DFL_PERM:
            continue
        if len(consumers.get(transpose.output[0], [])) != 1 or len(after) != 1:
            continue  # another node reads the transposed or softmaxed tensor
        conv = after[0]
        if conv.op_type != "Conv" or len(conv.input) != 2 or conv.input[1] not in weights:
            continue
        w = numpy_helper.to_array(weights[conv.input[1]])
        if w.shape[0] != 1 or w.shape[2:] != (1, 1) or w.shape[1] < 2:
            continue
        if any(o.name in (transpose.output[0], softmax.output[0]) for o in graph.output):
            continue
        _rewrite(graph, transpose=transpose, softmax=softmax, conv=conv, w=w, consumers=consumers)
        return None
    return "no DFL pattern (Transpose [0, 2, 1, 3] → Softmax(axis=1) → 1×1 Conv)"


def _rewrite(
    graph: onnx.GraphProto,
    *,
    transpose: onnx.NodeProto,
    softmax: onnx.NodeProto,
    conv: onnx.NodeProto,
    w: np.ndarray,
    consumers: dict[str, list[onnx.NodeProto]],
) -> None:
    for a in transpose.attribute:
        if a.name == "perm":
            a.ints[:] = LAST_AXIS_PERM
    for a in softmax.attribute:
        if a.name == "axis":
            a.i = -1
    taken = {t.name for t in graph.initializer}
    name = f"{conv.input[1]}__last_axis"
    while name in taken:
        name += "_"
    graph.initializer.append(numpy_helper.from_array(w.reshape(-1, 1).astype(np.float32), name))
    if len(consumers.get(conv.input[1], [])) == 1:  # the Conv's weights are used nowhere else
        graph.initializer.remove(next(t for t in graph.initializer if t.name == conv.input[1]))
    matmul = helper.make_node(
        "MatMul", [softmax.output[0], name], [conv.output[0]], name=f"{conv.name}__matmul"
    )
    at = list(graph.node).index(conv)
    graph.node.remove(conv)
    graph.node.insert(at, matmul)
    stale = {transpose.output[0], softmax.output[0], conv.output[0]}
    for info in [v for v in graph.value_info if v.name in stale]:
        graph.value_info.remove(info)  # their shapes changed: let ONNX Runtime infer them


def _axis(node: onnx.NodeProto) -> int | None:
    return next((a.i for a in node.attribute if a.name == "axis"), None)


def _perm(node: onnx.NodeProto) -> list[int] | None:
    return next((list(a.ints) for a in node.attribute if a.name == "perm"), None)
