"""`sard bench` — median/p90 of ``session.run`` alone and of the whole ``detect()`` call.

Quantized variants (``--modes int8,w8a16``) are taken from ``--int8``/``--w8a16`` files, or made
on the fly from ``--calib DIR`` (cached under ``--work``). The frame is ``--image`` (default: a
1920×1080 frame of noise, so the letterbox does real work). All rows are measured round-robin
(one run of each per round), so their ratios are comparable on a shared CPU. Without
``--sizes`` and ``--tiling`` the one row is the operating point in force (``--size``, the
config, then the model's manifest), so `sard bench` with no options times what flies.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np

from sard.cli.args import finite
from sard.cli.detect import add_model_args, cli_keys, detect_config
from sard.detect.bench import Case, bench_interleaved
from sard.detect.detector import Detector, Settings
from sard.detect.operating import given_sources
from sard.detect.quantize import quantize
from sard.detect.store import resolve_model
from sard.errors import EXIT_OK, InputError, UsageError
from sard.output import emit_json, emit_table

COLUMNS = ("model", "size", "mode", "tiling", "passes", "run_ms_median", "run_ms_p90",
           "detect_ms_median", "detect_ms_p90", "overhead_ms_median", "overhead_pct")  # fmt: skip


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser("bench", help="time the detector", description=__doc__)
    add_model_args(parser, tiling=False)
    parser.add_argument(
        "--sizes", help="comma-separated input sizes (default: the operating point's)"
    )
    parser.add_argument("--modes", default="fp32", help="comma-separated: fp32,int8,w8a16")
    parser.add_argument(
        "--tiling",
        dest="tilings",
        help="comma-separated: off, auto, RxC (default: the operating point's)",
    )
    parser.add_argument("--alt", type=finite, help="altitude for auto tiling, m")
    parser.add_argument("--hfov", type=finite, help="horizontal FOV for auto tiling, deg")
    parser.add_argument("--image", help="frame to run (default: 1920x1080 noise)")
    parser.add_argument("--runs", type=int, default=20, help="timed runs per row")
    parser.add_argument("--warmup", type=int, default=3, help="untimed runs first")
    parser.add_argument("--calib", help="calibration images for on-the-fly quantization")
    parser.add_argument("--int8", help="a ready int8 model (skips quantization)")
    parser.add_argument("--w8a16", help="a ready w8a16 model (skips quantization)")
    parser.add_argument("--work", help="where on-the-fly quantized models are kept")
    parser.add_argument("--json", action="store_true", help="print a JSON list of rows")
    parser.set_defaults(handler=run)


def _ints(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x]
    except ValueError as err:
        raise UsageError(f"--sizes {text!r}: expected comma-separated integers") from err


def run(args: argparse.Namespace) -> int:
    cfg = detect_config(args)
    src = resolve_model(cfg.model)
    modes = [m for m in args.modes.split(",") if m]
    bad = [m for m in modes if m not in ("fp32", "int8", "w8a16")]
    if bad:
        raise UsageError(f"--modes: unknown {bad}; choose from fp32, int8, w8a16")
    if args.image:
        image = cv2.imread(args.image, cv2.IMREAD_COLOR)
        if image is None:
            raise InputError(f"{args.image}: unreadable image")
        frame = np.asarray(image, np.uint8)
    else:
        frame = np.random.default_rng(0).integers(0, 255, (1080, 1920, 3), dtype=np.uint8)
    with tempfile.TemporaryDirectory(prefix="sard-bench-") as tmp:
        work = Path(args.work or tmp)
        work.mkdir(parents=True, exist_ok=True)
        paths: dict[str, Path] = {"fp32": src}
        for mode in modes:
            if mode == "fp32":
                continue
            given = getattr(args, mode)
            if given:
                paths[mode] = Path(given)
                continue
            paths[mode] = work / f"{src.stem}_{mode}.onnx"
            if not paths[mode].exists():
                if not args.calib:
                    raise UsageError(f"--modes {mode}: give --{mode} MODEL or --calib DIR")
                quantize(src, paths[mode], mode, Path(args.calib), manifest_path=None)
        given = given_sources(cfg, cli_keys(args))
        sizes: list[int | None] = [*_ints(args.sizes)] if args.sizes else [cfg.input_size]
        cases = []
        for size in sizes:
            for mode in modes:
                det = Detector.load(
                    paths[mode], input_size=size, threads=cfg.threads,
                    settings=Settings.from_config(cfg), providers=cfg.providers,
                    given={**given, "input_size": "cli"} if args.sizes else given,
                )  # fmt: skip
                tilings = args.tilings.split(",") if args.tilings else [det.settings.tiling]
                cases += [Case(det, tiling, mode, src.name) for tiling in tilings if tiling]
        # Round-robin over every row: on a shared CPU the rows' ratios stay comparable.
        rows = [
            r.as_dict()
            for r in bench_interleaved(cases, frame, runs=args.runs, warmup=args.warmup,
                                       alt_m=args.alt, hfov_deg=args.hfov)
        ]  # fmt: skip
    if args.json:
        emit_json(rows)
    else:
        emit_table(rows, COLUMNS)
    return EXIT_OK
