"""`sard model tune MODEL DATASET --split val` — choose the model's operating point on
validation data and, with ``--write``, put it in the model's manifest.

Each input size × tiling is run once on the split; precision and recall at every threshold of
``--confs`` come from the same matches; ``--max-ms`` keeps the sizes × tilings that fit the
CPU budget (milliseconds per image, as the run measured them). The point chosen has the
highest recall whose precision is at least ``--min-precision`` (else the highest F2), the
cheaper one on a tie (`sard.detect.tune`); a point at the lowest threshold swept is a
warning (``warnings`` in ``--json``): the sweep may have stopped short of it. A split named
``eval`` or ``test`` is refused: a selection made on an evaluation set would make its later
report meaningless. ``--write``
rewrites the sidecar ``MODEL.json`` (input size, threshold, tiling; the other keys kept); the
model card, if there is one, is text for people: say the new point there.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sard.cli.detect import detect_config, load_detector
from sard.cli.eval import score_detector
from sard.detect.bootstrap import at_thresholds, f_beta
from sard.detect.eval import load_dataset
from sard.detect.manifest import sidecar_paths
from sard.detect.tiling import grid_of
from sard.detect.tune import CONFS, MIN_PRECISION, Candidate, as_row, at_edge, choose, write
from sard.errors import EXIT_OK, UsageError
from sard.output import emit_json, emit_line, emit_table, emit_warning

EVALUATION_SPLITS = ("eval", "test")


def register(msub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = msub.add_parser(
        "tune",
        help="choose the operating point on a validation split",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("model", metavar="MODEL", help="ONNX model: a path or a store name")
    p.add_argument("dataset", help="YOLO folder, data.yaml, or folder with --split")
    p.add_argument("--split", help="validation list (a file, or a name in DATASET/splits)")
    p.add_argument("--manifest", help="manifest JSON (default: sidecar/metadata/built-in)")
    p.add_argument("--sizes", default="", help="comma-separated input sizes (default: model's)")
    p.add_argument("--tilings", default="off", help="comma-separated: off, RxC (default off)")
    p.add_argument("--confs", default=",".join(f"{c:g}" for c in CONFS), help="thresholds")
    p.add_argument(
        "--min-precision", type=float, default=MIN_PRECISION,
        help=f"precision the chosen point must keep (default {MIN_PRECISION:g})",
    )  # fmt: skip
    p.add_argument(
        "--max-ms", type=float,
        help="only sizes x tilings whose eval took at most this per image (the CPU budget)",
    )  # fmt: skip
    p.add_argument("--threads", type=int, help="onnxruntime intra-op threads (default 2)")
    p.add_argument("--limit", type=int, help="an evenly spread subset of N images")
    p.add_argument("--write", action="store_true", help="write the point to MODEL.json")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=run)


def _parsed(args: argparse.Namespace) -> tuple[list[int | None], list[str], list[float]]:
    if args.split and Path(args.split).stem.lower() in EVALUATION_SPLITS:
        raise UsageError(
            f"--split {args.split}: an evaluation split; choose the operating point on a "
            "validation split carved from training data, and report on eval afterwards"
        )
    try:
        sizes: list[int | None] = [int(s) for s in args.sizes.split(",") if s] or [None]
        confs = [float(c) for c in args.confs.split(",") if c]
    except ValueError as err:
        raise UsageError(f"--sizes/--confs: {err}") from err
    tilings = [t for t in args.tilings.split(",") if t]
    for t in tilings:
        if t != "off" and grid_of(t) is None:
            raise UsageError(f"--tilings {t}: expected off or RxC such as 2x3 (auto needs "
                             "each frame's altitude)")  # fmt: skip
    if not confs or not all(0 < c <= 1 for c in confs):
        raise UsageError(f"--confs {args.confs}: thresholds in (0, 1]")
    if args.max_ms is not None and not args.max_ms > 0:
        raise UsageError(f"--max-ms {args.max_ms:g}: expected a positive budget")
    if not 0 <= args.min_precision <= 1:
        raise UsageError(f"--min-precision {args.min_precision:g}: expected 0 … 1")
    return sizes, tilings or ["off"], confs


def run(args: argparse.Namespace) -> int:
    sizes, tilings, confs = _parsed(args)
    samples = load_dataset(Path(args.dataset), args.split, limit=args.limit)
    cands: list[Candidate] = []
    detector = None
    for size in sizes:
        for tiling in tilings:
            ns = argparse.Namespace(
                model=args.model, manifest=args.manifest, config=None, conf=None, size=size,
                threads=args.threads, tiling=tiling, alt=None, hfov=None, json=True,
                no_progress=True, dataset=args.dataset, split=args.split,
            )  # fmt: skip
            detector = load_detector(detect_config(ns), ns)
            record, matches = score_detector(detector, samples, ns)
            ms = 1000.0 * float(record["seconds"]) / max(int(record["images"]), 1)
            for conf, precision, recall in at_thresholds(matches, confs):
                cands.append(Candidate(
                    int(record["size"]), tiling, conf, precision, recall,
                    f_beta(precision, recall, 2.0), float(record["map50"]), ms,
                ))  # fmt: skip
    assert detector is not None  # sizes and tilings are never empty
    affordable = [c for c in cands if args.max_ms is None or c.ms_per_image <= args.max_ms]
    if not affordable:
        fastest = min(c.ms_per_image for c in cands)
        raise UsageError(f"--max-ms {args.max_ms:g}: the fastest candidate took {fastest:.0f} ms "
                         "per image")  # fmt: skip
    chosen, why = choose(affordable, args.min_precision)
    edge = at_edge(chosen, confs)
    if edge:
        emit_warning(edge)
    written = None
    if args.write:
        target = sidecar_paths(detector.path)[0]
        write(target, detector.manifest, chosen)
        written = str(target)
    if args.json:
        emit_json({"model": detector.path.name, "dataset": args.dataset, "split": args.split,
                   "criterion": why, "chosen": as_row(chosen),
                   "candidates": [as_row(c) for c in cands], "written": written,
                   "warnings": [edge] if edge else []})  # fmt: skip
        return EXIT_OK
    emit_table([{**as_row(c), "chosen": "*" if c == chosen else ""} for c in cands])
    emit_line(
        f"chosen: size {chosen.size}, tiling {chosen.tiling}, conf {chosen.conf:g} "
        f"(P {chosen.precision:.3f}, R {chosen.recall:.3f}; {why})"
    )
    if written:
        emit_line(f"written: {written}")
    return EXIT_OK
