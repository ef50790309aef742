"""`sard detect SOURCE…` — run the person detector on images, folders, videos and cameras.

A SOURCE is an image file, a folder of images (name order), a video file, an ``rtsp://`` URL or
a ``/dev/videoN`` camera (read as `camera.source` is, with `[camera]`'s mode). One line per
image or frame, then one summary line per source (frames, persons, seconds); the first line
names the model. A camera or stream stops after ``--max-frames`` (default 100), a video at its
end or after ``--max-frames``.

Exit code 0 when every source was read, 2 when any image or source was unreadable (its line
carries ``error``; the others still run) or the model is missing, damaged or refused.
"""

from __future__ import annotations

import argparse
import re
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from pydantic import ValidationError

from sard.camera import CameraUnavailable, make_source
from sard.camera.files import IMAGE_SUFFIXES
from sard.cli.args import add_config, config_of, finite
from sard.config import format_validation_errors
from sard.config.camera import CameraConfig
from sard.config.detect import DetectConfig
from sard.detect.detector import Detector, DetectResult
from sard.errors import EXIT_OK, EXIT_USAGE, SardError, UsageError
from sard.output import emit_json, emit_line, emit_warning


def add_model_args(parser: argparse.ArgumentParser, *, tiling: bool = True) -> None:
    """The options `detect`, `eval` and `bench` share (defaults: `[detect]`, then the model's
    operating point, then `[detect]`'s built-in defaults: `sard.detect.operating`)."""
    parser.add_argument("--model", help="ONNX model (default: detect.model, $SARD_MODEL, store)")
    parser.add_argument("--manifest", help="manifest JSON (default: sidecar/metadata/built-in)")
    add_config(parser, "sard TOML config whose [detect] section sets defaults")
    parser.add_argument(
        "--conf", type=finite, help="score threshold (default: config, model, 0.25)"
    )
    parser.add_argument("--size", type=int, help="model input size (default: config, model)")
    parser.add_argument("--threads", type=int, help="onnxruntime intra-op threads (default 2)")
    if tiling:
        parser.add_argument("--tiling", help="off | auto | RxC (default: config, model, auto)")
        parser.add_argument("--alt", type=finite, help="altitude above ground, m (auto tiling)")
        parser.add_argument("--hfov", type=finite, help="horizontal field of view, deg")


_FLAGS = (
    ("model", "model"),
    ("manifest", "manifest"),
    ("conf", "conf"),
    ("size", "input_size"),
    ("threads", "threads"),
    ("tiling", "tiling"),
)
"""Command-line options and the `[detect]` keys they set."""


def cli_keys(args: argparse.Namespace) -> set[str]:
    """The `[detect]` keys this command line sets (they win over the config and the manifest)."""
    return {key for opt, key in _FLAGS if getattr(args, opt, None) is not None}


def detect_config(args: argparse.Namespace) -> DetectConfig:
    """`[detect]` from ``--config`` (or defaults) with the command-line overrides applied; the
    keys neither sets stay unset (``model_fields_set``), for the manifest's operating point."""
    base = config_of(args).detect
    overrides = {key: getattr(args, opt) for opt, key in _FLAGS if key in cli_keys(args)}
    try:
        return DetectConfig.model_validate({**base.model_dump(exclude_unset=True), **overrides})
    except ValidationError as err:
        raise UsageError(f"bad option: {'; '.join(format_validation_errors(err))}") from err


def load_detector(cfg: DetectConfig, args: argparse.Namespace) -> Detector:
    """The detector for `detect` and `eval`, at the manifest's operating point where neither a
    flag nor the config sets a value.

    ``auto`` tiling on still images needs the altitude and field of view (ground sampling
    distance): a user who asked for it without ``--alt`` and ``--hfov`` is refused (exit 2,
    before the model loads); the model's or the built-in ``auto`` runs one full-frame pass per
    image, as the daemon does without altitude, and says so in one warning."""
    cli = cli_keys(args)
    no_gsd = None in (getattr(args, "alt", None), getattr(args, "hfov", None))
    asked = "tiling" in cli or "tiling" in cfg.model_fields_set
    if no_gsd and asked and cfg.tiling == "auto":
        where = "--tiling auto" if "tiling" in cli else 'detect.tiling = "auto"'
        raise UsageError(
            f"{where} needs the altitude and field of view (--alt M --hfov DEG) to plan tiles; "
            "pass them, or --tiling off or RxC such as 2x3"
        )
    detector = Detector.from_config(cfg, cli=cli)
    if no_gsd and detector.settings.tiling == "auto":
        emit_warning(  # named: `eval --against` loads two models, each may say it
            f"{detector.path.name}: tiling auto ({detector.point.sources['tiling']}) without "
            "--alt and --hfov: one full-frame pass per image, as in flight without altitude; "
            "pass --alt M --hfov DEG or --tiling RxC for tiles"
        )
    return detector


LIVE_FRAMES = 100
"""Frames read from a camera or stream when ``--max-frames`` does not say: it never ends."""


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser(
        "detect",
        help="detect people in images",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "sources", nargs="+", metavar="SOURCE",
        help="image file, folder of images, video file, rtsp:// URL or /dev/videoN",
    )  # fmt: skip
    add_model_args(parser)
    parser.add_argument(
        "--max-frames", type=_positive, metavar="N",
        help=f"frames per video or camera (default: a whole video; {LIVE_FRAMES} from a camera "
        "or stream)",
    )  # fmt: skip
    parser.add_argument("--save", help="write annotated JPEGs into this folder")
    parser.add_argument("--json", action="store_true", help="one JSON object per line")
    parser.set_defaults(handler=run)


def detections_json(result: DetectResult, names: tuple[str, ...]) -> dict[str, Any]:
    """One image's or frame's result (size, time, tiles, boxes) as a JSON object."""
    return {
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


@dataclass(slots=True)
class _Tally:
    """One source's summary line."""

    source: str
    kind: str
    frames: int = 0
    persons: int = 0
    with_persons: int = 0
    unreadable: int = 0
    error: str | None = None

    def add(self, persons: int) -> None:
        self.frames += 1
        self.persons += persons
        self.with_persons += persons > 0


def _kind(source: str) -> str:
    if "://" in source:
        return "stream"  # rtsp(s)://; `sard.camera` names any other scheme it refuses
    if source.startswith("/dev/"):
        return "camera"
    path = Path(source)
    if path.is_dir():
        return "folder"
    if path.suffix.lower() in IMAGE_SUFFIXES or not path.is_file():
        return "image"
    return "video"


def _frames(source: str, camera: CameraConfig, limit: int | None) -> Iterator[np.ndarray[Any, Any]]:
    """The frames of a video, stream or camera through `sard.camera`'s own source for it (not
    paced, not looped), up to ``limit``; `CameraUnavailable` when it cannot be opened or is
    lost."""
    try:
        cfg = CameraConfig.model_validate(
            {**camera.model_dump(), "source": source, "realtime": False, "loop": False}
        )
    except ValidationError as err:
        raise UsageError(f"{source}: {'; '.join(format_validation_errors(err))}") from err
    src = make_source(cfg)
    src.open()
    try:
        count = 0
        while limit is None or count < limit:
            got = src.read()
            if got is None:
                return
            count += 1
            yield got.image
    finally:
        src.close()


def _stem(source: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", Path(source.rstrip("/")).stem) or "stream"


class _Run:
    """Detect on every source, one output line per image or frame and a summary per source."""

    def __init__(self, args: argparse.Namespace, detector: Detector, camera: CameraConfig) -> None:
        self.args, self.detector, self.camera = args, detector, camera
        self.save = Path(args.save) if args.save else None

    def model(self) -> None:
        d = self.detector
        record = {"path": str(d.path), "name": d.manifest.name, "head": d.manifest.head,
                  "input_size": d.input_size, "sha256": d.sha256[:12],
                  "operating_point": d.point.as_dict()}  # fmt: skip
        if self.args.json:
            emit_json({"model": record})
        else:
            emit_line(f"model: {d.path} ({d.manifest.name or d.manifest.head}, "
                      f"{d.input_size} px, sha256 {d.sha256[:12]})")  # fmt: skip
            emit_line(f"operating point: {d.point.describe()}")

    def frame(self, tally: _Tally, name: dict[str, Any], frame: np.ndarray[Any, Any],
              save_as: str) -> None:  # fmt: skip
        result = self.detector.detect(np.asarray(frame, np.uint8), self.args.alt, self.args.hfov)
        record = {**name, **detections_json(result, self.detector.manifest.classes)}
        tally.add(len(result.detections))
        if self.save is not None:
            cv2.imwrite(str(self.save / f"{save_as}.jpg"), annotate(frame, result))
        if self.args.json:
            emit_json(record)
            return
        boxes = " ".join(
            f"[{d['box'][0]:.0f},{d['box'][1]:.0f},{d['box'][2]:.0f},{d['box'][3]:.0f}"
            f" {d['score']:.2f}]"
            for d in record["detections"]
        )
        label = name.get("image") or f"{name['source']} frame {name['frame']}"
        emit_line(
            f"{label}: {record['width']}x{record['height']} {record['ms']:.1f} ms "
            f"{record['tiles']} pass(es) {len(record['detections'])} person(s) {boxes}"
        )

    def image(self, tally: _Tally, image: str) -> None:
        frame = cv2.imread(image, cv2.IMREAD_COLOR) if Path(image).is_file() else None
        if frame is None:
            tally.unreadable += 1
            reason = "no such file" if not Path(image).exists() else "unreadable image"
            if self.args.json:
                emit_json({"image": image, "error": reason})
            else:
                emit_line(f"{image}: error: {reason}")
            return
        self.frame(tally, {"image": image}, frame, Path(image).stem)

    def source(self, source: str) -> _Tally:
        kind = _kind(source)
        tally = _Tally(source, kind)
        if kind == "image":
            self.image(tally, source)
        elif kind == "folder":
            images = sorted(p for p in Path(source).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not images:
                tally.error = "no images"
            for image in images:
                self.image(tally, str(image))
        else:
            live = kind in ("stream", "camera")
            limit = self.args.max_frames or (LIVE_FRAMES if live else None)
            try:
                for k, frame in enumerate(_frames(source, self.camera, limit)):
                    self.frame(tally, {"source": source, "frame": k}, frame,
                               f"{_stem(source)}_{k:06d}")  # fmt: skip
            except CameraUnavailable as err:
                tally.error = str(err)
            if tally.frames == 0 and tally.error is None:
                tally.error = "no frame"
        return tally

    def summary(self, tally: _Tally, seconds: float) -> None:
        record = {"source": tally.source, "kind": tally.kind, "frames": tally.frames,
                  "persons": tally.persons, "frames_with_persons": tally.with_persons,
                  "unreadable": tally.unreadable, "seconds": round(seconds, 3),
                  "model": self.detector.path.name, "error": tally.error}  # fmt: skip
        if self.args.json:
            emit_json({"summary": record})
            return
        problems = f", {tally.unreadable} unreadable" if tally.unreadable else ""
        problems += f", error: {tally.error}" if tally.error else ""
        emit_line(
            f"summary {tally.source} ({tally.kind}): {tally.frames} frame(s), {tally.persons} "
            f"person(s) in {tally.with_persons} frame(s), {seconds:.1f} s{problems}"
        )


def run(args: argparse.Namespace) -> int:
    cfg = detect_config(args)
    camera = config_of(args).camera
    detector = load_detector(cfg, args)
    job = _Run(args, detector, camera)
    if job.save is not None:
        job.save.mkdir(parents=True, exist_ok=True)
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # we report bad images
    job.model()
    failed = 0
    for source in args.sources:
        started = time.monotonic()
        try:
            tally = job.source(source)
        except SardError as err:  # a source sard.camera refuses (an unknown scheme…)
            tally = _Tally(source, _kind(source), error=str(err))
        job.summary(tally, time.monotonic() - started)
        failed += bool(tally.unreadable or tally.error)
    return EXIT_USAGE if failed else EXIT_OK
