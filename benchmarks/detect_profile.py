"""Where session.run spends its time, by operator type (onnxruntime's own profiler).

    nice -n 10 .venv/bin/python benchmarks/detect_profile.py MODEL.onnx [INT8.onnx …] --size 640

Explains quantization results: e.g. whether int8 time goes to QLinearConv or to the
element-wise QLinearSigmoid/QLinearMul that SiLU becomes (fp32 fuses it into one QuickGelu).
"""

from __future__ import annotations

import argparse
import json
import os
from collections import defaultdict
from pathlib import Path

import numpy as np
import onnxruntime as ort


def profile(path: Path, size: int, runs: int, threads: int) -> dict[str, float]:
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
    by_op: dict[str, float] = defaultdict(float)
    for ev in events:
        if ev.get("cat") == "Node" and ev.get("name", "").endswith("_kernel_time"):
            by_op[ev["args"]["op_name"]] += ev["dur"] / 1e3 / (runs + 3)
    return dict(sorted(by_op.items(), key=lambda kv: -kv[1]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("models", nargs="+")
    ap.add_argument("--size", type=int, default=640)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    for m in args.models:
        ops = profile(Path(m), args.size, args.runs, args.threads)
        total = sum(ops.values())
        top = {k: round(v, 2) for k, v in list(ops.items())[:8]}
        print(json.dumps({"model": Path(m).name, "size": args.size,
                          "kernel_ms_per_run": round(total, 2), "top_ms": top}))  # fmt: skip


if __name__ == "__main__":
    main()
