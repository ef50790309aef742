"""Detector benchmarks that are not a table row: pre+post overhead and memory over 1,000 frames.

    nice -n 10 .venv/bin/python benchmarks/detect_bench.py overhead --size 640 --runs 40
    nice -n 10 .venv/bin/python benchmarks/detect_bench.py memory --frames 1000 --size 320
    .venv/bin/python benchmarks/detect_bench.py rect --size 640 --runs 30 [--model M]
    .venv/bin/python benchmarks/detect_bench.py input --size 640 --runs 40 [--square]
    .venv/bin/python benchmarks/detect_bench.py resize --runs 200
    .venv/bin/python benchmarks/detect_bench.py bands --size 640 --runs 60 [--square]
    .venv/bin/python benchmarks/detect_bench.py output --size 640 --runs 60 [--square]
    .venv/bin/python benchmarks/detect_bench.py models --size 960 --runs 30 [--models A,B,...]

`overhead` measures, inside the same detect() calls, the time spent outside session.run
(letterbox + decode + NMS + mapping) as a share of session.run, on a real 1920x1080 frame.
`memory` runs N frames (cycling real frames, alternating untiled and 2x2 tiled) and reports RSS
and Python-heap growth between frame 100 and frame N: per-frame growth should be ~0.
`rect` times detect() with the square letterbox against the frame's aspect (`detect.rect`),
interleaved on the same real frames. `input` times detect() four ways in turn on the same
frames: the float blob built in Python or the uint8 input converted by the graph
(`detect.uint8_input`), each with plain bilinear resizing or the exact odd-factor shortcut
(`preprocess.interpolation`; "bilinear" patches it out, as sard resized before it).
`resize` times the letterbox's parts alone on the same frames, interleaved: cv2.resize to
640×360 bilinear and with the shortcut, and the float conversion of the resized frame.
`bands` times detect() with the float conversion in one band from a resized copy (sard up to
session 3: the module's MAX_BANDS set to 1 and the subsampled view patched out), in equal row
bands side by side (read straight from the frame when the shrink is an exact one), and with
the calling thread's band larger (`preprocess.CALLER_SHARE`, the default), interleaved on the
same frames.
`output` times detect() with the model's final transpose kept (sard up to session 3) and
dropped (`sard.detect.graph_output`, the default), interleaved on the same frames.
`models` times detect() of several models in turn on the same frames (default: the project's
RGB model against YOLOX-nano, the permissive COCO alternative), each at the same input size.
`--square` runs `overhead`/`memory`/`input` with the square.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sard.detect import graph_output, preprocess
from sard.detect.detector import Detector, DetectResult, Settings
from sard.logs import configure_logging

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
FRAMES = SHARED / "data" / "aerial" / "uav-sar-mountains-beaches" / "images"


def _model(path: str | None) -> Path:
    return Path(path or os.environ.get("SARD_MODEL") or
                SHARED / "models" / "yolox_nano_coco_dyn.onnx")  # fmt: skip


def _frames(n: int) -> list[np.ndarray]:
    paths = sorted(FRAMES.glob("beach*.jpg"))[:n] or sorted(FRAMES.glob("*.jpg"))[:n]
    return [np.asarray(cv2.imread(str(p)), np.uint8) for p in paths]


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def overhead(args: argparse.Namespace) -> None:
    det = Detector.load(_model(args.model), input_size=args.size, threads=args.threads,
                        settings=Settings(tiling="off", rect=not args.square))  # fmt: skip
    frame = _frames(1)[0]
    for _ in range(5):
        det.detect(frame)
    run, over, pre, post = [], [], [], []
    shape = det.input_shape(frame.shape[1], frame.shape[0])
    lb = det._letterboxer(shape)
    for _ in range(args.runs):
        r = det.detect(frame)
        run.append(r.run_ms)
        over.append(r.ms - r.run_ms)
        t0 = time.perf_counter()
        blob, _ = lb(frame)
        t1 = time.perf_counter()
        out = det.run(blob)
        t2 = time.perf_counter()
        det.decode(out, 0.25, shape)
        t3 = time.perf_counter()
        pre.append((t1 - t0) * 1e3)
        post.append((t3 - t2) * 1e3)
    row = {
        "model": det.path.name, "size": args.size, "input": "x".join(map(str, shape)),
        "frame": f"{frame.shape[1]}x{frame.shape[0]}",
        "runs": args.runs, "run_ms_median": round(float(np.median(run)), 2),
        "overhead_ms_median": round(float(np.median(over)), 3),
        "letterbox_ms_median": round(float(np.median(pre)), 3),
        "decode_ms_median": round(float(np.median(post)), 3),
        "overhead_pct": round(100 * float(np.median(over)) / float(np.median(run)), 2),
    }  # fmt: skip
    print(json.dumps(row))


def memory(args: argparse.Namespace) -> None:
    det = Detector.load(_model(args.model), input_size=args.size, threads=args.threads,
                        settings=Settings(tiling="off", rect=not args.square))  # fmt: skip
    frames = _frames(4)
    tracemalloc.start()
    samples = {}
    base_heap = 0
    for i in range(1, args.frames + 1):
        det.detect(frames[i % len(frames)], tiling="2x2" if i % 2 else "off")
        if i in (100, args.frames // 2, args.frames):
            gc.collect()
            heap = tracemalloc.get_traced_memory()[0]
            if i == 100:
                base_heap = heap
            samples[i] = {"rss_mb": round(_rss_mb(), 2), "py_heap_kb": round(heap / 1024, 1)}
    tracemalloc.stop()
    first, last = samples[100], samples[args.frames]
    n = args.frames - 100
    print(json.dumps({
        "model": det.path.name, "size": args.size, "frames": args.frames, "samples": samples,
        "rss_growth_kb_per_frame": round((last["rss_mb"] - first["rss_mb"]) * 1024 / n, 3),
        "rss_growth_kb_per_frame_second_half": round(
            (last["rss_mb"] - samples[args.frames // 2]["rss_mb"]) * 1024
            / (args.frames - args.frames // 2), 3),
        "py_heap_growth_bytes_per_frame": round(
            (last["py_heap_kb"] * 1024 - base_heap) / n, 1),
    }))  # fmt: skip


def rect(args: argparse.Namespace) -> None:
    """Square versus the frame's aspect, one detect() of each in turn on real 1920x1080 frames."""
    model = _model(args.model)
    dets = {
        r: Detector.load(
            model,
            input_size=args.size,
            threads=args.threads,
            settings=Settings(tiling="off", rect=r),
        )
        for r in (False, True)
    }
    frames = _frames(3)
    ms: dict[bool, list[float]] = {False: [], True: []}
    runs: dict[bool, list[float]] = {False: [], True: []}
    for i in range(args.runs + 3):
        for r, det in dets.items():
            res = det.detect(frames[i % len(frames)])
            if i >= 3:
                ms[r].append(res.ms)
                runs[r].append(res.run_ms)
    sq, rc = float(np.median(ms[False])), float(np.median(ms[True]))
    print(json.dumps({
        "model": dets[True].path.name, "size": args.size, "runs": args.runs,
        "square_input": "x".join(map(str, dets[False].input_shape(1920, 1080))),
        "rect_input": "x".join(map(str, dets[True].input_shape(1920, 1080))),
        "square_detect_ms": round(sq, 2), "rect_detect_ms": round(rc, 2),
        "square_run_ms": round(float(np.median(runs[False])), 2),
        "rect_run_ms": round(float(np.median(runs[True])), 2),
        "rect_over_square": round(rc / sq, 3),
    }))  # fmt: skip


def _interleaved(
    variants: dict[str, Callable[[np.ndarray], DetectResult]], runs: int
) -> dict[str, tuple[list[float], list[float]]]:
    """One detect() of each variant in turn on three real frames, 3 warm-up rounds:
    per variant the (whole-call ms, session.run ms) lists."""
    frames = _frames(3)
    got: dict[str, tuple[list[float], list[float]]] = {k: ([], []) for k in variants}
    for i in range(runs + 3):
        for name, detect in variants.items():
            res = detect(frames[i % len(frames)])
            if i >= 3:
                got[name][0].append(res.ms)
                got[name][1].append(res.run_ms)
    return got


def _timings(ms: list[float], run: list[float], base_ms: float) -> dict[str, float]:
    """Medians of one variant and its overhead, as the rows of `input`/`bands`/`output` print."""
    detect, run_ms = float(np.median(ms)), float(np.median(run))
    over = float(np.median(np.subtract(ms, run)))
    return {
        "detect_ms_median": round(detect, 2), "run_ms_median": round(run_ms, 2),
        "overhead_ms_median": round(over, 3), "overhead_pct": round(100 * over / run_ms, 2),
        "detect_over_baseline": round(detect / base_ms, 3),
    }  # fmt: skip


def input_layouts(args: argparse.Namespace) -> None:
    """Float blob vs uint8 input × bilinear vs the exact shortcut, interleaved."""
    model = _model(args.model)
    dets = {
        u8: Detector.load(model, input_size=args.size, threads=args.threads,
                          settings=Settings(tiling="off", rect=not args.square, uint8_input=u8))
        for u8 in (False, True)
    }  # fmt: skip
    exact = preprocess.interpolation

    def bilinear(src_w: int, src_h: int, w: int, h: int) -> int:
        return int(cv2.INTER_LINEAR)

    def variant(u8: bool, shortcut: bool) -> Callable[[np.ndarray], DetectResult]:
        def detect(frame: np.ndarray) -> DetectResult:
            preprocess.interpolation = exact if shortcut else bilinear
            return dets[u8].detect(frame)

        return detect

    keys = [(u8, shortcut) for u8 in (False, True) for shortcut in (False, True)]
    got = _interleaved({str(k): variant(*k) for k in keys}, args.runs)
    preprocess.interpolation = exact
    base = float(np.median(got[str((False, False))][0]))
    for u8, shortcut in keys:
        print(json.dumps({
            "model": model.name, "size": args.size,
            "input": "x".join(map(str, dets[u8].input_shape(1920, 1080))),
            "layout": "uint8 NHWC, graph converts" if u8 else "float NCHW, Python converts",
            "resize": "exact shortcut" if shortcut else "bilinear", "runs": args.runs,
            **_timings(*got[str((u8, shortcut))], base),
        }))  # fmt: skip


def bands(args: argparse.Namespace) -> None:
    """One band from a resized copy, equal row bands, and the default shares, interleaved."""
    det = Detector.load(_model(args.model), input_size=args.size, threads=args.threads,
                        settings=Settings(tiling="off", rect=not args.square))  # fmt: skip
    default = (preprocess.MAX_BANDS, preprocess.subsampled, preprocess.CALLER_SHARE)

    def no_view(image: np.ndarray, w: int, h: int) -> None:
        return None

    variants = {
        "one band, resized copy": (1, no_view, 1.0),
        "row bands, equal shares": (default[0], default[1], 1.0),
        "row bands, caller's share larger": default,
    }

    def variant(n: int, sub: Any, share: float) -> Callable[[np.ndarray], DetectResult]:
        def detect(frame: np.ndarray) -> DetectResult:
            preprocess.MAX_BANDS, preprocess.subsampled, preprocess.CALLER_SHARE = n, sub, share
            return det.detect(frame)

        return detect

    got = _interleaved({k: variant(*v) for k, v in variants.items()}, args.runs)
    preprocess.MAX_BANDS, preprocess.subsampled, preprocess.CALLER_SHARE = default
    base = float(np.median(got["one band, resized copy"][0]))
    for name, (n, _, share) in variants.items():
        print(json.dumps({
            "model": det.path.name, "size": args.size,
            "input": "x".join(map(str, det.input_shape(1920, 1080))), "conversion": name,
            "bands": n, "caller_share": share, "runs": args.runs, **_timings(*got[name], base),
        }))  # fmt: skip


def output_layout(args: argparse.Namespace) -> None:
    """The graph's final transpose kept against dropped, interleaved."""
    model = _model(args.model)
    settings = Settings(tiling="off", rect=not args.square)
    adapted = Detector.load(model, input_size=args.size, threads=args.threads, settings=settings)
    drop = graph_output.drop_final_transpose

    def keep(model: object) -> str | None:
        return "kept by the benchmark"

    graph_output.drop_final_transpose = keep
    kept = Detector.load(model, input_size=args.size, threads=args.threads, settings=settings)
    graph_output.drop_final_transpose = drop
    variants = {"transpose kept": kept, "transpose dropped": adapted}
    got = _interleaved({k: d.detect for k, d in variants.items()}, args.runs)
    base = float(np.median(got["transpose kept"][0]))
    for name, det in variants.items():
        print(json.dumps({
            "model": model.name, "size": args.size,
            "input": "x".join(map(str, adapted.input_shape(1920, 1080))), "output": name,
            "output_transposed": det.output_transposed, "runs": args.runs,
            **_timings(*got[name], base),
        }))  # fmt: skip


def resize_parts(args: argparse.Namespace) -> None:
    """The letterbox's steps alone (a hot loop): bilinear vs shortcut resize, conversion."""
    frames = [f for f in _frames(3) if f.shape[:2] == (1080, 1920)]
    w, h = 640, 360
    out = np.empty((h, w, 3), np.uint8)
    blob = np.empty((3, h, w), np.float32)

    shortcut = preprocess.interpolation(1920, 1080, w, h)

    def bilinear(frame: np.ndarray) -> None:
        cv2.resize(frame, (w, h), dst=out, interpolation=cv2.INTER_LINEAR)

    def exact(frame: np.ndarray) -> None:
        cv2.resize(frame, (w, h), dst=out, interpolation=shortcut)

    def convert(_: np.ndarray) -> None:
        for c, plane in enumerate(cv2.split(out)[::-1]):
            np.multiply(plane, np.float32(1 / 255), out=blob[c], casting="unsafe")

    steps = {"resize_bilinear": bilinear, "resize_shortcut": exact, "convert_float_rgb": convert}
    ms: dict[str, list[float]] = {k: [] for k in steps}
    for i in range(args.runs):
        for name, step in steps.items():
            t0 = time.perf_counter()
            step(frames[i % len(frames)])
            ms[name].append((time.perf_counter() - t0) * 1e3)
    medians = {f"{k}_ms_median": round(float(np.median(v)), 3) for k, v in ms.items()}
    print(json.dumps({"frame": "1920x1080", "to": f"{w}x{h}", "runs": args.runs, **medians}))


def models(args: argparse.Namespace) -> None:
    """Several models at one input size, interleaved: medians and ratio to the first."""
    paths = [Path(p) for p in args.models.split(",")]
    dets = {
        p.name: Detector.load(p, input_size=args.size, threads=args.threads,
                              settings=Settings(tiling="off", rect=not args.square))
        for p in paths
    }  # fmt: skip
    got = _interleaved({k: d.detect for k, d in dets.items()}, args.runs)
    first = float(np.median(got[paths[0].name][0]))
    for name, (ms, run) in got.items():
        print(json.dumps({"model": name, "size": args.size, "rect": not args.square,
                          "runs": args.runs, **_timings(ms, run, first)}))  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "what",
        choices=("overhead", "memory", "rect", "input", "resize", "bands", "output", "models"),
    )
    ap.add_argument("--model")
    ap.add_argument("--size", type=int, default=640)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--square", action="store_true", help="square letterbox (detect.rect off)")
    ap.add_argument(
        "--models",
        default=f"{Path(__file__).resolve().parents[1] / 'models/rgb/yolo11n-wise-rgb.onnx'},"
        f"{SHARED / 'models' / 'yolox_nano_coco_dyn.onnx'}",
        help="comma-separated ONNX files for `models` (ratios are to the first)",
    )
    args = ap.parse_args()
    cv2.setNumThreads(1)
    {
        "overhead": overhead,
        "memory": memory,
        "rect": rect,
        "input": input_layouts,
        "resize": resize_parts,
        "bands": bands,
        "output": output_layout,
        "models": models,
    }[args.what](args)


if __name__ == "__main__":
    configure_logging("warning", stream=sys.stderr)  # no per-frame debug lines on stdout
    main()
