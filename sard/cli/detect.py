"""`sard detect IMAGES…` — run the person detector on image files, one JSON line per image.

Exit code 0 when every image was read, 2 when any was unreadable (its line carries ``error``;
the others still run) or the model is missing, damaged or refused.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from pydantic import ValidationError

from sard.cli.args import add_config, config_of, finite
from sard.config import format_validation_errors
from sard.config.detect import DetectConfig
from sard.detect.detector import Detector, DetectResult, Settings
from sard.detect.store import resolve_model
from sard.errors import EXIT_OK, EXIT_USAGE, UsageError
from sard.output import emit_json, emit_line


def add_model_args(parser: argparse.ArgumentParser, *, tiling: bool = True) -> None:
    """The options `detect`, `eval` and `bench` share (defaults come from `[detect]`)."""
    parser.add_argument("--model", help="ONNX model (default: detect.model, $SARD_MODEL, store)")
    parser.add_argument("--manifest", help="manifest JSON (default: sidecar/metadata/built-in)")
    add_config(parser, "sard TOML config whose [detect] section sets defaults")
    parser.add_argument("--conf", type=finite, help="score threshold (default 0.25)")
    parser.add_argument("--size", type=int, help="model input size (default: the manifest's)")
    parser.add_argument("--threads", type=int, help="onnxruntime intra-op threads (default 2)")
    if tiling:
        parser.add_argument("--tiling", help="off | auto | RxC (default: auto)")
        parser.add_argument("--alt", type=finite, help="altitude above ground, m (auto tiling)")
        parser.add_argument("--hfov", type=finite, help="horizontal field of view, deg")


def detect_config(args: argparse.Namespace) -> DetectConfig:
    """`[detect]` from ``--config`` (or defaults) with the command-line overrides applied."""
    base = config_of(args).detect
    overrides: dict[str, Any] = {}
    for opt, key in (("model", "model"), ("manifest", "manifest"), ("conf", "conf"),
                     ("size", "input_size"), ("threads", "threads"),
                     ("tiling", "tiling")):  # fmt: skip
        value = getattr(args, opt, None)
        if value is not None:
            overrides[key] = value
    try:
        return DetectConfig.model_validate({**base.model_dump(), **overrides})
    except ValidationError as err:
        raise UsageError(f"bad option: {'; '.join(format_validation_errors(err))}") from err


def load_detector(cfg: DetectConfig, *, settings: Settings | None = None) -> Detector:
    return Detector.load(
        resolve_model(cfg.model),
        manifest=cfg.manifest,
        input_size=cfg.input_size,
        threads=cfg.threads,
        settings=settings or Settings.from_config(cfg),
        providers=cfg.providers,
    )


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser("detect", help="detect people in images", description=__doc__)
    parser.add_argument("images", nargs="+", help="image files")
    add_model_args(parser)
    parser.add_argument("--save", help="write annotated JPEGs into this folder")
    parser.add_argument("--json", action="store_true", help="one JSON object per image")
    parser.set_defaults(handler=run)


def result_json(image: str, result: DetectResult, names: tuple[str, ...]) -> dict[str, Any]:
    return {
        "image": image,
        "width": result.width,
        "height": result.height,
        "ms": round(result.ms, 2),
        "tiles": result.tiles,
        "tiling": result.plan.reason,
        "detections": [
            {
                "box": [round(v, 1) for v in d.box],
                "score": round(d.score, 4),
                "class": names[d.class_id] if d.class_id < len(names) else str(d.class_id),
            }
            for d in result.detections
        ],
    }


def annotate(frame: np.ndarray[Any, Any], result: DetectResult) -> np.ndarray[Any, Any]:
    out = frame.copy()
    for x0, y0, x1, y1 in result.plan.tiles:
        cv2.rectangle(out, (x0, y0), (x1 - 1, y1 - 1), (255, 160, 0), 1)
    for d in result.detections:
        x1, y1, x2, y2 = (round(v) for v in d.box)
        cv2.rectangle(out, (x1, y1), (x2, y2), (0, 0, 255), 2)
        cv2.putText(
            out,
            f"{d.score:.2f}",
            (x1, max(12, y1 - 4)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (0, 0, 255),
            1,
            cv2.LINE_AA,
        )
    return out


def run(args: argparse.Namespace) -> int:
    cfg = detect_config(args)
    detector = load_detector(cfg)
    save = Path(args.save) if args.save else None
    if save is not None:
        save.mkdir(parents=True, exist_ok=True)
    failed = 0
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # we report bad images
    for image in args.images:
        frame = cv2.imread(image, cv2.IMREAD_COLOR) if Path(image).is_file() else None
        if frame is None:
            failed += 1
            reason = "no such file" if not Path(image).exists() else "unreadable image"
            if args.json:
                emit_json({"image": image, "error": reason})
            else:
                emit_line(f"{image}: error: {reason}")
            continue
        result = detector.detect(np.asarray(frame, np.uint8), args.alt, args.hfov)
        record = result_json(image, result, detector.manifest.classes)
        if save is not None:
            cv2.imwrite(str(save / (Path(image).stem + ".jpg")), annotate(frame, result))
        if args.json:
            emit_json(record)
        else:
            boxes = " ".join(
                f"[{d['box'][0]:.0f},{d['box'][1]:.0f},{d['box'][2]:.0f},{d['box'][3]:.0f}"
                f" {d['score']:.2f}]"
                for d in record["detections"]
            )
            emit_line(
                f"{image}: {record['width']}x{record['height']} {record['ms']:.1f} ms "
                f"{record['tiles']} pass(es) {len(record['detections'])} person(s) {boxes}"
            )
    return EXIT_USAGE if failed else EXIT_OK
