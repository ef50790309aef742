"""A uint8 NHWC input in front of the model, so that OpenCV's frame layout goes straight in.

A detector wants a float NCHW blob (RGB or BGR, /255 or raw). Building it in Python is one more
pass over the resized frame (split into planes, convert, scale), done in row bands on all cores
since session 4 (`sard.detect.preprocess`). Prepending ``Cast → Mul(1/255) → Transpose →
Gather(RGB)`` to the graph hands that work to ONNX Runtime instead. Measured on this 2-core CPU
(`detect_bench.py input`, docs/detection.md) it moves the cost rather than removing it:
``session.run`` grows by about what Python saved; against the banded Python conversion a
whole frame takes 1.11× the time (session 3, against the single-threaded one: 0.97–1.05×), so
`detect.uint8_input` is off by default; it is for execution providers that take uint8
natively. The adapted graph is built in memory when the detector loads; the model file and its
hash are untouched, and the new input keeps the old input's name. Models whose input is not
float ``[N, 3, H, W]`` keep the float blob.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from sard.detect.manifest import Manifest

MIN_OPSET = 7
"""Cast with a ``to`` attribute, Mul with broadcasting, Gather: all present from opset 7."""


def adapt(model: onnx.ModelProto, manifest: Manifest, name: str | None) -> str | None:
    """Give ``model`` (in place) a uint8 ``[N, H, W, 3]`` BGR input; ``None`` on success, else
    why the model cannot take one (it is then left as it was)."""
    graph = model.graph
    inputs = {i.name: i for i in graph.input}
    initialisers = {t.name for t in graph.initializer}
    candidates = [i for i in graph.input if i.name not in initialisers]
    chosen = inputs.get(name) if name else (candidates[0] if candidates else None)
    if chosen is None:
        return f"no input {name!r}" if name else "no graph input"
    tensor = chosen.type.tensor_type
    if tensor.elem_type != TensorProto.FLOAT:
        return f"input {chosen.name} is not float32"
    dims = list(tensor.shape.dim)
    if len(dims) != 4 or dims[1].dim_value != 3:
        return f"input {chosen.name} is not [N, 3, H, W]"
    opset = next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), 0)
    if opset < MIN_OPSET:
        return f"opset {opset} < {MIN_OPSET}"
    if any(a.type in (onnx.AttributeProto.GRAPH, onnx.AttributeProto.GRAPHS)
           for n in graph.node for a in n.attribute):  # fmt: skip
        return "the graph has subgraphs (If/Loop), which may read the input by name"
    if any(out.name == chosen.name for out in graph.output):
        return f"input {chosen.name} is also a graph output"

    taken = {t for n in graph.node for t in (*n.input, *n.output)} | set(inputs) | initialisers

    def fresh(stem: str) -> str:
        out, k = f"{chosen.name}__{stem}", 0
        while out in taken:
            k += 1
            out = f"{chosen.name}__{stem}{k}"
        taken.add(out)
        return out

    nchw = fresh("nchw")
    for node in graph.node:
        for k, used in enumerate(node.input):
            if used == chosen.name:
                node.input[k] = nchw
    nodes: list[onnx.NodeProto] = []
    cur = fresh("float")
    nodes.append(helper.make_node("Cast", [chosen.name], [cur], to=TensorProto.FLOAT))
    if manifest.scale == "div255":
        k255 = fresh("inv255")
        graph.initializer.append(numpy_helper.from_array(np.array(1 / 255, np.float32), k255))
        scaled = fresh("scaled")
        nodes.append(helper.make_node("Mul", [cur, k255], [scaled]))
        cur = scaled
    if manifest.channel_order == "rgb":
        planar = fresh("bgr")
        nodes.append(helper.make_node("Transpose", [cur], [planar], perm=[0, 3, 1, 2]))
        order = fresh("rgb_index")
        graph.initializer.append(numpy_helper.from_array(np.array([2, 1, 0], np.int64), order))
        nodes.append(helper.make_node("Gather", [planar, order], [nchw], axis=1))
    else:
        nodes.append(helper.make_node("Transpose", [cur], [nchw], perm=[0, 3, 1, 2]))

    n, _, h, w = dims
    new_input = helper.make_tensor_value_info(
        chosen.name, TensorProto.UINT8, [_dim(n), _dim(h), _dim(w), 3]
    )
    position = list(graph.input).index(chosen)
    graph.input.remove(chosen)
    graph.input.insert(position, new_input)
    for node in reversed(nodes):
        graph.node.insert(0, node)
    return None


def _dim(d: onnx.TensorShapeProto.Dimension) -> int | str | None:
    if d.HasField("dim_value"):
        return int(d.dim_value)
    if d.HasField("dim_param"):
        return str(d.dim_param)
    return None
