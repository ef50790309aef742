"""Drop a model's final ``[1, C, N] → [1, N, C]`` transpose and read its output channel-first.

YOLOX exports (and some YOLOv5 ones) end with ``Transpose(perm=[0, 2, 1])``: every anchor's
85 values are laid out in a row. The head decoder wants the opposite access: one channel
(objectness) over all anchors first, then a few rows. So the session spends time rearranging
1.7 MB (640×384 input) that the decoder then reads with a 340-byte stride, a cache line per
anchor. Removing that last node in memory gives the channel-first tensor; the detector hands
the decoder its transposed *view*, so the decoders and every number stay the same while the
transpose is done nowhere (`benchmarks/detect_bench.py output`, docs/detection.md). The model
file and its hash are untouched; a graph where the node is missing, is another permutation,
or whose result is also used inside the graph keeps its output as it is.
"""

from __future__ import annotations

import onnx
from onnx import helper

TRANSPOSE_NC = [0, 2, 1]


def drop_final_transpose(model: onnx.ModelProto) -> str | None:
    """Make the first graph output the input of its final ``[0, 2, 1]`` transpose (in place);
    ``None`` on success, else why not (the model is then left as it was)."""
    graph = model.graph
    if not graph.output:
        return "no graph output"
    output = graph.output[0]
    producers = [n for n in graph.node if output.name in n.output]
    if len(producers) != 1 or producers[0].op_type != "Transpose":
        return f"output {output.name} is not made by a Transpose"
    node = producers[0]
    perm = next((list(a.ints) for a in node.attribute if a.name == "perm"), None)
    if perm != TRANSPOSE_NC:
        return f"final Transpose has perm {perm}, not {TRANSPOSE_NC}"
    if any(a.type in (onnx.AttributeProto.GRAPH, onnx.AttributeProto.GRAPHS)
           for n in graph.node for a in n.attribute):  # fmt: skip
        return "the graph has subgraphs (If/Loop), which may read the output by name"
    source = node.input[0]
    if any(output.name in n.input for n in graph.node) or any(
        o.name == source for o in graph.output
    ):
        return f"output {output.name} or its source is also used elsewhere in the graph"
    graph.node.remove(node)
    graph.output.remove(output)
    elem = output.type.tensor_type.elem_type
    graph.output.insert(0, helper.make_tensor_value_info(source, elem, None))
    return None
