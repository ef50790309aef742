"""`sard eval DATASET` — precision/recall/F1 at the threshold and COCO mAP on a person dataset.

DATASET is a YOLO folder (``images/``, ``labels/``), a ``data.yaml``, or with ``--split`` a
folder plus a text file of image paths relative to it (``--split eval`` also finds
``DATASET/splits/eval.txt``). Scored with faster-coco-eval. ``--bootstrap N`` adds 95 %
intervals from N resamples of the images. ``--against MODEL`` scores a second model on the
same images with the same options, ``--against FILE.json`` takes a run saved with
``--save-matches`` (any model and options, the same images), and adds the paired difference in
mAP@0.5 and mAP@0.5:0.95 (this run − the other) with intervals, and the share of resamples
in which this run's mAP@0.5 was higher.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from sard.cli.detect import add_model_args, detect_config, load_detector
from sard.config.detect import DetectConfig
from sard.detect.bootstrap import Bootstrap, ImageMatches, Interval, bootstrap, paired
from sard.detect.detector import Detector
from sard.detect.eval import EVAL_CONF, Sample, evaluate, load_dataset
from sard.detect.matches import load_matches, save_matches
from sard.errors import EXIT_OK, UsageError
from sard.output import emit_json, emit_line, emit_table

AGAINST_RESAMPLES = 1000
"""Resamples for ``--against`` when ``--bootstrap`` is not given."""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser(
        "eval", help="score the detector on a labelled dataset", description=__doc__
    )
    parser.add_argument("dataset", help="YOLO folder, data.yaml, or folder with --split")
    parser.add_argument("--split", help="text file of image paths (or a name in DATASET/splits)")
    parser.add_argument("--limit", type=int, help="evaluate an evenly spread subset of N images")
    add_model_args(parser)
    parser.add_argument(
        "--against",
        metavar="MODEL|FILE",
        help="a second model, or a --save-matches file, to compare with (paired bootstrap)",
    )
    parser.add_argument(
        "--save-matches", metavar="FILE", help="write the per-image matches (JSON) for --against"
    )
    parser.add_argument(
        "--bootstrap",
        type=int,
        metavar="N",
        help=f"95%% intervals from N image resamples (default: off; {AGAINST_RESAMPLES} "
        "with --against)",
    )
    parser.add_argument("--seed", type=int, default=0, help="resampling seed (default 0)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(handler=run)


Scored = tuple[dict[str, Any], tuple[ImageMatches, ...]]


def _score(cfg: DetectConfig, samples: list[Sample], args: argparse.Namespace) -> Scored:
    return score_detector(load_detector(cfg, args), samples, args)


def score_detector(detector: Detector, samples: list[Sample], args: argparse.Namespace) -> Scored:
    """One eval run of ``detector`` at its operating point: the record and per-image matches
    (`sard model tune` sweeps thresholds over the matches)."""
    point = detector.settings  # the operating point: its threshold is where P/R are read
    if not args.json:
        emit_line(f"{detector.path.name}: operating point {detector.point.describe()}")
    detector.settings = dataclasses.replace(point, conf=EVAL_CONF, max_detections=300)

    def detect(frame: Any) -> list[tuple[tuple[float, float, float, float], float]]:
        return [(d.box, d.score) for d in detector.detect(frame, args.alt, args.hfov)]

    result = evaluate(detect, samples, point.conf, progress=not args.no_progress)
    record = {
        "dataset": args.dataset,
        "split": args.split,
        "model": detector.path.name,
        "size": detector.input_size,
        "tiling": point.tiling,
        **result.as_dict(),
        "operating_point": detector.point.as_dict(),
    }
    return record, result.matches


def _bounds(iv: Interval) -> list[float]:
    return [iv.low, iv.high]


def _range(value: Any) -> Any:
    """A table cell: an interval as ``low–high``."""
    if isinstance(value, list):
        return "–".join(f"{v:.3f}" for v in value)
    return value


def _with_intervals(record: dict[str, Any], b: Bootstrap) -> dict[str, Any]:
    return {
        **record,
        "bootstrap": b.resamples,
        "map50_ci": _bounds(b.map50),
        "map50_95_ci": _bounds(b.map50_95),
        "precision_ci": _bounds(b.precision),
        "recall_ci": _bounds(b.recall),
    }


def _is_saved(against: str | None) -> bool:
    return against is not None and against.endswith(".json")


def run(args: argparse.Namespace) -> int:
    for option, value, least in (("--bootstrap", args.bootstrap, 1), ("--limit", args.limit, 1),
                                 ("--seed", args.seed, 0)):  # fmt: skip
        if value is not None and value < least:
            raise UsageError(f"{option} must be at least {least}, got {value}")
    resamples = args.bootstrap or (AGAINST_RESAMPLES if args.against else 0)
    saved = load_matches(Path(args.against)) if _is_saved(args.against) else None  # fail early
    samples = load_dataset(Path(args.dataset), args.split, limit=args.limit)
    runs = [_score(detect_config(args), samples, args)]
    if args.save_matches:
        save_matches(Path(args.save_matches), *runs[0])
    if args.against:
        if saved is None:
            cfg = detect_config(argparse.Namespace(**{**vars(args), "model": args.against,
                                                     "manifest": None}))  # fmt: skip
            saved = _score(cfg, samples, args)
        runs.append(saved)
    difference: dict[str, Any] | None = None
    if len(runs) == 2:  # first: the check that both runs saw the same images is paired()'s
        try:
            d = paired(runs[0][1], runs[1][1], resamples=resamples, seed=args.seed)
        except ValueError as err:
            raise UsageError(f"{args.against}: {err}") from err
        difference = {
            "map50": d.map50.value,
            "map50_ci": _bounds(d.map50),
            "map50_95": d.map50_95.value,
            "map50_95_ci": _bounds(d.map50_95),
            "a_better": d.a_better,
            "bootstrap": d.resamples,
        }
    records = [record for record, _ in runs]
    if resamples:
        for i, (record, matches) in enumerate(runs):
            b = bootstrap(matches, float(record["conf"]), resamples=resamples, seed=args.seed)
            records[i] = _with_intervals(record, b)
    if args.json:
        emit_json({**records[0], "against": records[1], "difference": difference}
                  if difference else records[0])  # fmt: skip
        return EXIT_OK
    hidden = ("dataset", "split", "operating_point")  # the point: the line before the table
    emit_table([{k: _range(v) for k, v in r.items() if k not in hidden} for r in records])
    if difference is not None:
        names = f"{records[0]['model']} − {records[1]['model']}"
        for label, key in (("mAP@0.5", "map50"), ("mAP@0.5:0.95", "map50_95")):
            lo, hi = difference[f"{key}_ci"]
            emit_line(f"{label} {names}: {difference[key]:+.3f} (95% {lo:+.3f} … {hi:+.3f})")
        emit_line(f"ahead on mAP@0.5 in {difference['a_better']:.0%} of {resamples} resamples")
    return EXIT_OK
