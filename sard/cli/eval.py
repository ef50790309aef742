"""`sard eval DATASET` — precision/recall/F1 at the threshold and COCO mAP on a person dataset.

DATASET is a YOLO folder (``images/``, ``labels/``), a ``data.yaml``, or with ``--split`` a
folder plus a text file of image paths relative to it (``--split eval`` also finds
``DATASET/splits/eval.txt``). Scored with faster-coco-eval.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from sard.cli.detect import add_model_args, detect_config, load_detector
from sard.cli.output import emit_json, emit_table
from sard.detect.detector import Settings
from sard.detect.eval import EVAL_CONF, evaluate, load_dataset
from sard.errors import EXIT_OK


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser(
        "eval", help="score the detector on a labelled dataset", description=__doc__
    )
    parser.add_argument("dataset", help="YOLO folder, data.yaml, or folder with --split")
    parser.add_argument("--split", help="text file of image paths (or a name in DATASET/splits)")
    parser.add_argument("--limit", type=int, help="evaluate an evenly spread subset of N images")
    add_model_args(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    cfg = detect_config(args)
    settings = dataclasses.replace(Settings.from_config(cfg), conf=EVAL_CONF, max_det=300)
    detector = load_detector(cfg, settings=settings)
    samples = load_dataset(Path(args.dataset), args.split, limit=args.limit)

    def detect(frame: Any) -> list[tuple[tuple[float, float, float, float], float]]:
        return [(d.box, d.score) for d in detector.detect(frame, args.alt, args.hfov)]

    result = evaluate(detect, samples, cfg.conf, progress=not args.no_progress)
    record = {
        "dataset": args.dataset,
        "split": args.split,
        "model": detector.path.name,
        "size": detector.input_size,
        "tiling": cfg.tiling,
        **result.as_dict(),
    }
    if args.json:
        emit_json(record)
    else:
        emit_table([{k: v for k, v in record.items() if k not in ("dataset", "split")}])
    return EXIT_OK
