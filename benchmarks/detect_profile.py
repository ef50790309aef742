"""Where session.run spends its time, by operator type (onnxruntime's own profiler).

    nice -n 10 .venv/bin/python benchmarks/detect_profile.py MODEL.onnx [INT8.onnx …] --size 640

Explains quantization results: e.g. whether int8 time goes to QLinearConv or to the
element-wise QLinearSigmoid/QLinearMul that SiLU becomes (fp32 fuses it into one QuickGelu).

    … detect_profile.py FP32.onnx --pair INT8.onnx --threads 1

``--pair`` matches each int8 QLinearConv to its fp32 Conv by node name and prints the sum of
both and the slowest int8 convolutions: the convolution kernels' own speed-up is the ceiling
of any int8 model's speed-up, whatever is done around them.
"""

from __future__ import annotations

import argparse
import json
import os
import re
from collections import defaultdict
from pathlib import Path

import numpy as np
import onnxruntime as ort


def node_ms(path: Path, size: int, runs: int, threads: int) -> dict[str, tuple[str, float]]:
    """Kernel ms per run of every node: name → (op type, ms)."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.enable_profiling = True
    opts.profile_file_prefix = f"/tmp/sard-profile-{os.getpid()}"
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    blob = np.random.default_rng(0).random((1, 3, size, size), dtype=np.float32) * 255
    for _ in range(3 + runs):  # the first runs are in the profile too; averaged over all
        sess.run(None, {name: blob})
    trace = Path(sess.end_profiling())
    events = json.loads(trace.read_text())
    trace.unlink()
    nodes: dict[str, tuple[str, float]] = {}
    for ev in events:
        if ev.get("cat") == "Node" and ev.get("name", "").endswith("_kernel_time"):
            name = ev["name"].removesuffix("_kernel_time")
            op, ms = nodes.get(name, (ev["args"]["op_name"], 0.0))
            nodes[name] = (op, ms + ev["dur"] / 1e3 / (runs + 3))
    return nodes


def by_op(nodes: dict[str, tuple[str, float]]) -> dict[str, float]:
    ops: dict[str, float] = defaultdict(float)
    for op, ms in nodes.values():
        ops[op] += ms
    return dict(sorted(ops.items(), key=lambda kv: -kv[1]))


def _conv_key(name: str) -> str:
    """The ONNX node a kernel ran for: fp32 Convs run as ``…/Conv_output_0_nchwc`` (NCHWc
    layout), int8 ones as ``…/Conv_token_N`` (ONNX Runtime's QDQ fusion)."""
    return re.sub(r"(_output_0_nchwc|_token_\d+)$", "", name)


def pair(fp32: Path, int8: Path, size: int, runs: int, threads: int) -> dict[str, object]:
    a = {_conv_key(k): ms for k, (op, ms) in node_ms(fp32, size, runs, threads).items()
         if op in ("Conv", "FusedConv")}  # fmt: skip
    b = {_conv_key(k): ms for k, (op, ms) in node_ms(int8, size, runs, threads).items()
         if op == "QLinearConv"}  # fmt: skip
    both = sorted(set(a) & set(b), key=lambda k: b[k] - a[k], reverse=True)
    fa, fb = sum(a[k] for k in both), sum(b[k] for k in both)
    return {
        "fp32": fp32.name, "int8": int8.name, "size": size, "threads": threads,
        "matched_convs": len(both), "unmatched": len(b) - len(both),
        "conv_ms_fp32": round(fa, 2), "conv_ms_int8": round(fb, 2),
        "conv_speedup": round(fa / fb, 3) if fb else None,
        "slower_in_int8": [(k, round(a[k], 2), round(b[k], 2)) for k in both if b[k] > a[k]][:8],
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("models", nargs="+")
    ap.add_argument("--size", type=int, default=640)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--pair", help="an int8 model of the (one) fp32 model: per-convolution")
    args = ap.parse_args()
    if args.pair:
        fp32, int8 = Path(args.models[0]), Path(args.pair)
        print(json.dumps(pair(fp32, int8, args.size, args.runs, args.threads)))
        return
    for m in args.models:
        ops = by_op(node_ms(Path(m), args.size, args.runs, args.threads))
        total = sum(ops.values())
        top = {k: round(v, 2) for k, v in list(ops.items())[:8]}
        print(json.dumps({"model": Path(m).name, "size": args.size,
                          "kernel_ms_per_run": round(total, 2), "top_ms": top}))  # fmt: skip


if __name__ == "__main__":
    main()
