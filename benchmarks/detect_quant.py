"""Quantization study: latency (interleaved, same process) and mAP@0.5 of fp32 vs variants.

    nice -n 10 .venv/bin/python benchmarks/detect_quant.py \
        --model ../shared/models/yolox_nano_coco_dyn.onnx \
        --calib /tmp/calib --variants int8,int8-pt,int8-qop --eval-limit 76

Variants: name → `QuantOptions`; see VARIANTS. Calibration images must come from train splits.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from sard.detect.detector import Detector, Settings
from sard.detect.eval import evaluate, load_dataset
from sard.detect.quantize import Mode, QuantOptions, quantize
from sard.logs import configure_logging

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
VARIANTS: dict[str, tuple[Mode, QuantOptions]] = {
    "int8": ("int8", QuantOptions()),
    "int8-all": ("int8", QuantOptions(exclude_tail=False)),
    "int8-pt": ("int8", QuantOptions(per_channel=False)),
    "int8-qop": ("int8", QuantOptions(fmt="qoperator")),
    "int8-rr": ("int8", QuantOptions(reduce_range=True)),
    "int8-entropy": ("int8", QuantOptions(method="entropy")),
    "int8-pct": ("int8", QuantOptions(method="percentile")),
    "int8-conv": ("int8", QuantOptions(op_types=("Conv",))),
    "int8-conv-qop": ("int8", QuantOptions(op_types=("Conv",), fmt="qoperator")),
    "int8-nosig": ("int8", QuantOptions(exclude_ops=("Sigmoid",))),
    "int8-ends": ("int8", QuantOptions(exclude_ends=True)),
    "int8-fsilu": ("int8", QuantOptions(float_silu=True)),
    "int8-fsilu-pt": ("int8", QuantOptions(float_silu=True, per_channel=False)),
    "w8a16": ("w8a16", QuantOptions()),
}


def latency(dets: dict[str, Detector], size: int, rounds: int) -> dict[str, float]:
    blob = np.random.default_rng(0).random((1, 3, size, size), dtype=np.float32) * 255
    times: dict[str, list[float]] = {k: [] for k in dets}
    for d in dets.values():
        d.run(blob)
    for _ in range(rounds):
        for k, d in dets.items():  # interleaved: every variant sees the same CPU weather
            t0 = time.perf_counter()
            d.run(blob)
            times[k].append((time.perf_counter() - t0) * 1e3)
    return {k: float(np.median(v)) for k, v in times.items()}


def accuracy(det: Detector, sets: list[str], limit: int | None) -> dict[str, float]:
    out = {}
    for name in sets:
        samples = load_dataset(SHARED / "data" / "aerial" / name, "eval", limit=limit)

        def run(frame: np.ndarray) -> list[tuple[tuple[float, float, float, float], float]]:
            return [(d.box, d.score) for d in det.detect(frame, conf=0.001, tiling="off")]

        out[name] = evaluate(run, samples, 0.25, progress=False).map50
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", required=True)
    ap.add_argument("--calib", required=True)
    ap.add_argument("--variants", default="int8")
    ap.add_argument("--size", type=int, default=640)
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--eval-limit", type=int, default=None)
    ap.add_argument("--sets", default="seadronessee-200,uav-sar-mountains-beaches")
    ap.add_argument("--work", default="/tmp/sard-quant")
    args = ap.parse_args()
    src = Path(args.model)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    settings = Settings(max_detections=300)
    dets = {"fp32": Detector.load(src, input_size=args.size, settings=settings)}
    for name in args.variants.split(","):
        mode, opts = VARIANTS[name]
        out = work / f"{src.stem}_{name}.onnx"
        if not out.exists():
            t0 = time.perf_counter()
            quantize(src, out, mode, Path(args.calib), n_calib=64, options=opts)
            print(f"# quantized {name} in {time.perf_counter() - t0:.0f} s", flush=True)
        dets[name] = Detector.load(out, input_size=args.size, settings=settings)
    lat = latency(dets, args.size, args.rounds)
    sets = [s for s in args.sets.split(",") if s]
    for name, det in dets.items():
        acc = accuracy(det, sets, args.eval_limit) if sets else {}
        row = {
            "model": src.name,
            "variant": name,
            "size": args.size,
            "bytes": det.path.stat().st_size,
            "run_ms": round(lat[name], 2),
            "speedup": round(lat["fp32"] / lat[name], 3),
            **{f"map50_{k}": round(v, 4) for k, v in acc.items()},
        }
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    configure_logging("warning", stream=sys.stderr)  # no per-frame debug lines on stdout
    cv2.setNumThreads(1)
    main()
