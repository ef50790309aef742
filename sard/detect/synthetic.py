"""Tiny synthetic detector models built with ``onnx.helper``, for tests and demos.

``constant_head_model`` writes a real ONNX graph — a 1×1 Conv over the input, a global mean,
then ``0 × features + rows`` — whose output is exactly the given rows in the chosen head's
layout whatever the image. It exercises loading, the manifest, the letterbox, a decoder, NMS
and quantization (the Conv is quantizable, the tail is not) in milliseconds.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import onnx
from onnx import TensorProto, helper, numpy_helper

from sard.detect.manifest import METADATA_KEY


def constant_head_model(
    path: Path,
    rows: npt.ArrayLike,
    *,
    head: str = "yolov5",
    input_size: int = 64,
    classes: Sequence[str] = ("person", "car"),
    dynamic: bool = True,
    opset: int = 17,
    manifest: dict[str, Any] | None = None,
    embed_manifest: bool = False,
    transpose_tail: bool = False,
) -> Path:
    """Write the model to ``path``; ``rows`` is [N, D] (D = 5+nc for yolov5/yolox, 4+nc for
    ultralytics, which is emitted transposed as [1, D, N]). With ``manifest`` a sidecar
    ``<stem>.json`` is written too (or embedded as ONNX metadata with ``embed_manifest``).
    ``transpose_tail`` (yolov5/yolox): the rows are held as [1, D, N] and the graph ends with
    ``Transpose(perm=[0, 2, 1])``, as YOLOX exports do."""
    data = np.asarray(rows, dtype=np.float32)
    n, d = data.shape
    tail = transpose_tail and head != "ultralytics"
    const = data.T[None] if head == "ultralytics" or tail else data[None]
    side: Any = "size" if dynamic else input_size
    images = helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, side, side])
    out_shape = [1, n, d] if tail else list(const.shape)
    output = helper.make_tensor_value_info("output", TensorProto.FLOAT, out_shape)
    weight = numpy_helper.from_array(np.full((4, 3, 1, 1), 0.01, dtype=np.float32), "conv_w")
    inits = [
        weight,
        numpy_helper.from_array(np.zeros(4, np.float32), "conv_b"),
        numpy_helper.from_array(const.astype(np.float32), "rows"),
        numpy_helper.from_array(np.zeros(1, np.float32), "zero"),
        numpy_helper.from_array(np.asarray([2, 3], np.int64), "axes"),
    ]
    nodes = [
        helper.make_node("Conv", ["images", "conv_w", "conv_b"], ["feat"], name="conv"),
        helper.make_node("ReduceMean", ["feat", "axes"], ["pooled"], keepdims=0,
                         name="pool") if opset >= 18 else
        helper.make_node("ReduceMean", ["feat"], ["pooled"], axes=[2, 3], keepdims=0,
                         name="pool"),
        helper.make_node("ReduceSum", ["pooled"], ["scalar"], keepdims=1, name="sum"),
        helper.make_node("Mul", ["scalar", "zero"], ["nil"], name="mul0"),
        helper.make_node("Add", ["rows", "nil"], ["channels" if tail else "output"],
                         name="add_rows"),
    ]  # fmt: skip
    if tail:
        nodes.append(helper.make_node("Transpose", ["channels"], ["output"], perm=[0, 2, 1]))
    if opset < 18:
        inits = [i for i in inits if i.name != "axes"]
    graph = helper.make_graph(nodes, "sard_constant_head", [images], [output], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model.ir_version = 8
    body = dict(manifest or {})
    if manifest is not None and embed_manifest:
        entry = model.metadata_props.add()
        entry.key, entry.value = METADATA_KEY, json.dumps(body)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    if manifest is not None and not embed_manifest:
        path.with_suffix(".json").write_text(json.dumps(body))
    del n, d
    return path


def tiny_manifest(head: str = "yolov5", input_size: int = 64, **extra: Any) -> dict[str, Any]:
    """A manifest for `constant_head_model`'s defaults (two classes, person = 0)."""
    return {
        "head": head, "input_size": input_size, "dynamic": True, "channel_order": "rgb",
        "scale": "div255", "letterbox": "center", "pad_value": 114,
        "classes": ["person", "car"], "person_classes": [0], "strides": [8, 16, 32], **extra,
    }  # fmt: skip
