"""A speed-only probe (issue 22): the same graph with every SiLU replaced by another activation.

    .venv/bin/python benchmarks/activation_swap.py MODEL.onnx OUT.onnx [--act Relu|LeakyRelu]

Each ``Mul(x, Sigmoid(x))`` whose Sigmoid feeds nothing else becomes one ``Relu`` (or
``LeakyRelu`` 0.1) node on ``x``; the rest of the graph and its weights are untouched, and the
model's sidecar manifest (without its sha256, which no longer holds) is written beside OUT.
The weights were trained with SiLU, so the file's *detections* mean nothing: it answers only
how fast the int8 file of a ReLU network would run (`sard model quantize OUT`, then
`benchmarks/detect_bench.py models`, docs/detection.md "Session 12").
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import onnx
from onnx import helper

from sard.detect.quantize import silu_nodes


def swap(model: onnx.ModelProto, act: str) -> int:
    """Replace the SiLUs of ``model`` (`sard.detect.quantize.silu_nodes`) in place whose Sigmoid
    feeds nothing but its Mul; the number replaced."""
    graph = model.graph
    readers = Counter(name for n in graph.node for name in n.input)
    names = silu_nodes(model)
    pairs = dict(zip(names[1::2], names[0::2], strict=True))  # Mul name -> its Sigmoid's
    by_name = {n.name: n for n in graph.node}
    replaced: dict[str, onnx.NodeProto] = {}
    for mul_name, sig_name in pairs.items():
        mul, sig = by_name[mul_name], by_name[sig_name]
        if readers[sig.output[0]] != 1:
            continue
        node = helper.make_node(act, [sig.input[0]], list(mul.output), name=f"{mul_name}_{act}")
        if act == "LeakyRelu":
            node.attribute.append(helper.make_attribute("alpha", 0.1))
        replaced[mul_name] = node
    dropped = {pairs[m] for m in replaced}
    nodes = [replaced.get(n.name, n) for n in graph.node if n.name not in dropped]
    del graph.node[:]
    graph.node.extend(nodes)
    onnx.checker.check_model(model)
    return len(replaced)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--act", choices=("Relu", "LeakyRelu"), default="Relu")
    args = ap.parse_args()
    model = onnx.load(str(args.model))
    n = swap(model, args.act)
    onnx.save(model, str(args.out))
    sidecar = args.model.with_suffix(".json")
    if sidecar.is_file():
        data = json.loads(sidecar.read_text("utf-8"))
        data.pop("sha256", None)
        args.out.with_suffix(".json").write_text(json.dumps(data, indent=2) + "\n", "utf-8")
    print(f"{n} SiLU -> {args.act}: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
