"""The person detector: one ONNX Runtime session, a manifest, tiling, and ``detect()``.

``Detector.load(path)`` finds the manifest (see `sard.detect.manifest`), checks the hash,
opens the session and runs one warm-up pass at the chosen input size so that a size the model
refuses or an output that does not fit the head fails at load time (``ModelError``), not on the
first frame. ``detect()`` is thread-safe: the session is shared (onnxruntime releases the GIL)
and each thread gets its own letterbox buffers.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import onnx
import onnxruntime as ort
import structlog

from sard.config.detect import DetectConfig
from sard.detect import graph_input, graph_output, metrics
from sard.detect.heads import (
    Candidates,
    FloatArray,
    decode_ultralytics,
    decode_yolov5,
    decode_yolox,
)
from sard.detect.manifest import Manifest, find_manifest, read_manifest_file, sha256_file
from sard.detect.postprocess import Detection, clip, concat, nmm, nms, to_detections
from sard.detect.preprocess import ImageArray, InputArray, Letterboxer
from sard.detect.store import resolve_model
from sard.detect.tiling import TilePlan, cap_passes, plan
from sard.errors import InputError, ModelError

log = structlog.get_logger("sard.detect")


@dataclass(frozen=True, slots=True)
class DetectResult:
    """What one frame gave: the detections, the tiling decision, and where the time went."""

    detections: list[Detection]
    plan: TilePlan
    ms: float
    """Wall time of the whole ``detect()`` call."""
    run_ms: float
    """Of which inside ``session.run`` (all passes)."""
    width: int = 0
    height: int = 0

    @property
    def tiles(self) -> int:
        """``session.run`` calls made for this frame."""
        return self.plan.passes

    def __iter__(self) -> Iterator[Detection]:
        return iter(self.detections)

    def __len__(self) -> int:
        return len(self.detections)


@dataclass(frozen=True, slots=True)
class Settings:
    """Per-detector knobs (the `[detect]` config section minus the model location)."""

    conf: float = 0.25
    iou: float = 0.45
    tiling: str = "auto"
    overlap: float = 0.2
    max_tiles: int = 12
    full_frame: bool = True
    min_person_px: float = 32.0
    max_det: int = 100
    merge: str = "nmm"
    merge_threshold: float = 0.5
    rect: bool = True
    uint8_input: bool = False

    @classmethod
    def from_config(cls, cfg: DetectConfig) -> Settings:
        return cls(
            conf=cfg.conf,
            iou=cfg.iou,
            tiling=cfg.tiling,
            overlap=cfg.tile_overlap,
            max_tiles=cfg.max_tiles,
            full_frame=cfg.full_frame_pass,
            min_person_px=cfg.min_person_px,
            max_det=cfg.max_detections,
            merge=cfg.tile_merge,
            merge_threshold=cfg.merge_threshold,
            rect=cfg.rect,
            uint8_input=cfg.uint8_input,
        )


def _input_dims(
    session: ort.InferenceSession, name: str | None, nhwc: bool
) -> tuple[str, Any, Any]:
    inputs = session.get_inputs()
    chosen = next((i for i in inputs if i.name == name), None) if name else inputs[0]
    if chosen is None:
        raise ModelError(f"model has no input {name!r} (inputs: {[i.name for i in inputs]})")
    shape = list(chosen.shape)
    if len(shape) != 4:
        raise ModelError(f"input {chosen.name} has shape {shape}; expected [1, 3, H, W]")
    return (chosen.name, shape[1], shape[2]) if nhwc else (chosen.name, shape[2], shape[3])


def _read_graph(path: Path) -> onnx.ModelProto | None:
    """The model as a protobuf, or None where onnx cannot read it (ORT then says why)."""
    try:
        return onnx.load(str(path))
    except Exception:  # DecodeError, OSError, ValueError…: reported by the session's load
        return None


def _plain_session(path: Path, opts: ort.SessionOptions) -> ort.InferenceSession:
    try:
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own untyped Fail/InvalidProtobuf
        reason = str(err).strip().splitlines()[0][:200]
        raise ModelError(f"{path}: cannot load (truncated or not ONNX?): {reason}") from err


@dataclass(frozen=True, slots=True)
class _Opened:
    session: ort.InferenceSession
    manifest: Manifest
    source: str
    uint8_input: bool
    output_transposed: bool


def _open(
    path: Path, opts: ort.SessionOptions, digest: str, explicit: Path | None, uint8: bool
) -> _Opened:
    """The session, read once: with the final transpose of a ``[1, N, 5+nc]`` head dropped
    (`sard.detect.graph_output`) and, if asked, a uint8 NHWC input (`sard.detect.graph_input`),
    both in memory; the plain file where a graph cannot be adapted (the reason is logged)."""
    model = _read_graph(path)
    if model is None:  # onnx cannot parse it: ONNX Runtime's own load says why
        session = _plain_session(path, opts)
        meta = dict(session.get_modelmeta().custom_metadata_map)
        man, source = find_manifest(path, meta, digest, explicit)
        return _Opened(session, man, source, False, False)
    meta = {p.key: p.value for p in model.metadata_props}
    man, source = find_manifest(path, meta, digest, explicit)
    transposed = False
    if man.head in ("yolox", "yolov5"):
        reason = graph_output.drop_final_transpose(model)
        transposed = reason is None
        if reason is not None:
            log.debug("detector.output_kept", model=str(path), reason=reason)
    nhwc = False
    if uint8:
        reason = graph_input.adapt(model, man, man.input_name)
        nhwc = reason is None
        if reason is not None:
            log.info("detector.float_input", model=str(path), reason=reason)
    if not (transposed or nhwc):
        return _Opened(_plain_session(path, opts), man, source, False, False)
    try:
        session = ort.InferenceSession(
            model.SerializeToString(), opts, providers=["CPUExecutionProvider"]
        )
    except Exception as err:  # an op or opset the adapted graph trips on: the file as it is
        log.info("detector.graph_kept", model=str(path), reason=str(err).splitlines()[0][:200])
        return _Opened(_plain_session(path, opts), man, source, False, False)
    return _Opened(session, man, source, nhwc, transposed)


@dataclass
class Detector:
    """A loaded model; build with `Detector.load` or `Detector.from_config`."""

    path: Path
    manifest: Manifest
    manifest_source: str
    sha256: str
    session: ort.InferenceSession
    input_name: str
    input_size: int
    settings: Settings = field(default_factory=Settings)
    free_aspect: bool = False
    """The session takes any height and width (both input dims symbolic): `Settings.rect`
    letterboxes to the frame's aspect instead of a square."""
    uint8_input: bool = False
    """The session was adapted to take uint8 NHWC BGR (`sard.detect.graph_input`)."""
    output_transposed: bool = False
    """The graph's final transpose was dropped (`sard.detect.graph_output`): `run` returns
    the channel-first output as a transposed view, the layout the head decoder expects."""
    _local: threading.local = field(default_factory=threading.local, repr=False)

    @classmethod
    def load(
        cls,
        path: Path | str,
        *,
        manifest: Path | str | None = None,
        input_size: int | None = None,
        threads: int = 2,
        settings: Settings | None = None,
    ) -> Detector:
        """Open ``path`` (see the module doc); every failure is a one-line `ModelError`."""
        path = Path(path)
        if not path.is_file():
            raise ModelError(f"{path}: no such model file")
        digest = sha256_file(path)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.log_severity_level = 3
        # No busy-waiting between runs: the detector shares the CPU with capture, tracking and
        # the link, and spinning pool threads would steal it from them (and from other sessions).
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        settings = settings or Settings()
        explicit = Path(manifest) if manifest is not None else None
        opened = _open(path, opts, digest, explicit, settings.uint8_input)
        session, man, source, uint8 = (
            opened.session,
            opened.manifest,
            opened.source,
            opened.uint8_input,
        )
        name, dim_h, dim_w = _input_dims(session, man.input_name, uint8)
        size = input_size or man.input_size
        fixed = [d for d in (dim_h, dim_w) if isinstance(d, int)]
        if fixed:
            if input_size is not None and any(d != input_size for d in fixed):
                raise ModelError(
                    f"{path}: fixed input {dim_w}x{dim_h}; input size {input_size} refused"
                )
            size = int(fixed[0])
        elif size % man.stride:
            raise ModelError(
                f"{path}: input size {size} refused: must be a multiple of {man.stride}"
            )
        free = man.dynamic and not fixed
        det = cls(path, man, source, digest, session, name, size, settings, free, uint8,
                  opened.output_transposed)  # fmt: skip
        det._warm_up()
        log.info(
            "detector.loaded",
            model=str(path),
            manifest=source,
            head=man.head,
            input_size=size,
            threads=threads,
            uint8_input=uint8,
            output_transposed=opened.output_transposed,
        )
        return det

    @classmethod
    def from_config(cls, cfg: DetectConfig, kind: str = "rgb") -> Detector:
        """The detector the `[detect]` section describes (model via `resolve_model`, whose
        last resort is the project's model for the camera ``kind``)."""
        return cls.load(
            resolve_model(cfg.model, kind),
            manifest=cfg.manifest,
            input_size=cfg.input_size,
            threads=cfg.threads,
            settings=Settings.from_config(cfg),
        )

    def blank(self, shape: tuple[int, int] | None = None) -> InputArray:
        """A zero input of ``shape`` = (width, height) (default: square) in this session's
        layout."""
        in_w, in_h = shape or (self.input_size, self.input_size)
        if self.uint8_input:
            return np.zeros((1, in_h, in_w, 3), np.uint8)
        return np.zeros((1, 3, in_h, in_w), np.float32)

    def _warm_up(self) -> None:
        blob = self.blank()
        try:
            out = self.run(blob)
        except ModelError:
            raise
        except Exception as err:
            reason = str(err).strip().splitlines()[0][:200]
            raise ModelError(
                f"{self.path}: input size {self.input_size} refused by the model: {reason}"
            ) from err
        self.decode(out, 2.0)  # checks the output layout against the head and classes

    @property
    def manifest_dict(self) -> dict[str, Any]:
        return self.manifest.model_dump(mode="json")

    def input_shape(self, src_w: int, src_h: int) -> tuple[int, int]:
        """Model input ``(width, height)`` for a source (or tile) of this size: the square
        ``input_size``, or with `Settings.rect` on a free-aspect model the frame's aspect —
        long side ``input_size``, short side rounded up to the stride (as Ultralytics' own
        rectangular inference), so the content is scaled exactly as in the square."""
        size = self.input_size
        if not (self.settings.rect and self.free_aspect):
            return size, size
        stride = self.manifest.stride
        scale = size / max(src_w, src_h)

        def side(n: int) -> int:
            return min(size, max(stride, -(-round(n * scale) // stride) * stride))

        return side(src_w), side(src_h)

    def _letterboxer(self, shape: tuple[int, int] | None = None) -> Letterboxer:
        """This thread's letterboxer for an input ``(width, height)`` (default: square)."""
        in_w, in_h = shape or (self.input_size, self.input_size)
        boxes: dict[tuple[int, int], Letterboxer] | None = getattr(self._local, "lbs", None)
        if boxes is None:
            boxes = self._local.lbs = {}
        lb = boxes.get((in_w, in_h))
        if lb is None:
            lb = boxes[(in_w, in_h)] = Letterboxer(
                self.manifest, in_w, in_h, uint8=self.uint8_input
            )
        return lb

    def run(self, blob: InputArray) -> FloatArray:
        """``session.run`` alone, first output (what `sard bench` times as ``run``; with a
        uint8 input it includes the graph's own conversion to the float blob)."""
        out = np.asarray(self.session.run(None, {self.input_name: blob})[0], dtype=np.float32)
        return out.transpose(0, 2, 1) if self.output_transposed else out

    def decode(
        self, out: FloatArray, conf: float, shape: tuple[int, int] | None = None
    ) -> Candidates:
        """Candidates from the first output of an input of ``shape`` = (width, height)."""
        in_w, in_h = shape or (self.input_size, self.input_size)
        m = self.manifest
        classes = np.asarray(m.person_classes, np.int64)
        if m.head == "ultralytics":
            return decode_ultralytics(out, conf, classes, m.num_classes)
        if m.head == "yolov5":
            return decode_yolov5(out, conf, classes, m.num_classes)
        return decode_yolox(
            out,
            conf,
            classes,
            m.num_classes,
            in_h=in_h,
            in_w=in_w,
            strides=m.strides,
        )

    def detect(
        self,
        frame_bgr: ImageArray,
        alt_m: float | None = None,
        hfov_deg: float | None = None,
        *,
        conf: float | None = None,
        tiling: str | None = None,
        max_passes: int | None = None,
        budget_s: float | None = None,
    ) -> DetectResult:
        """People in a BGR ``uint8`` frame; ``alt_m``/``hfov_deg`` feed ``auto`` tiling.

        The daemon's time budget: ``max_passes`` caps the plan (`tiling.cap_passes`), and past
        ``budget_s`` no further pass starts (the plan in the result is then what ran, reason
        ``budget-cut``; the full-frame pass, when there is one, always runs first)."""
        t0 = time.perf_counter()
        frame = _as_bgr(frame_bgr)
        s = self.settings
        threshold = s.conf if conf is None else conf
        height, width = frame.shape[:2]
        tp = plan(
            tiling or s.tiling,
            width,
            height,
            self.input_size,
            alt_m=alt_m,
            hfov_deg=hfov_deg,
            min_person_px=s.min_person_px,
            max_tiles=s.max_tiles,
            overlap=s.overlap,
            full_frame=s.full_frame,
        )
        if max_passes is not None:
            tp = cap_passes(tp, max_passes, width, height, overlap=s.overlap)
        windows = list(tp.tiles)
        if tp.full_frame or not windows:
            windows.insert(0, (0, 0, width, height))
        parts: list[Candidates] = []
        run_s = 0.0
        for done, (x0, y0, x1, y1) in enumerate(windows):
            if budget_s is not None and done and time.perf_counter() - t0 > budget_s:
                ran = windows[1:done] if tp.full_frame or not tp.tiles else windows[:done]
                tp = TilePlan(tuple(ran), tp.full_frame, tp.rows, tp.cols, "budget-cut",
                              tp.person_px)  # fmt: skip
                break
            shape = self.input_shape(x1 - x0, y1 - y0)
            blob, geom = self._letterboxer(shape)(frame[y0:y1, x0:x1], (x0, y0))
            r0 = time.perf_counter()
            out = self.run(blob)
            run_s += time.perf_counter() - r0
            cands = self.decode(out, threshold, shape)
            if len(cands):
                geom.to_source(cands.boxes)
                parts.append(nms(cands, s.iou, s.max_det))
        merged = concat(parts)
        if len(parts) > 1:
            merged = (
                nmm(merged, s.merge_threshold, s.max_det)
                if s.merge == "nmm"
                else nms(merged, s.iou, s.max_det)
            )
        dets = to_detections(clip(merged, width, height))[: s.max_det]
        elapsed = time.perf_counter() - t0
        metrics.FRAMES.labels(tp.reason).inc()
        metrics.PASSES.inc(tp.passes)
        metrics.TILES.observe(tp.passes)
        metrics.LATENCY.observe(elapsed)
        log.debug(
            "detect.frame",
            decision=tp.reason,
            grid=tp.grid,
            tiles=tp.passes,
            person_px=tp.person_px,
            detections=len(dets),
            ms=round(elapsed * 1e3, 2),
        )
        return DetectResult(dets, tp, elapsed * 1e3, run_s * 1e3, width, height)


def _as_bgr(frame: Any) -> ImageArray:
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8:
        raise InputError("frame must be a uint8 numpy array (BGR)")
    if frame.ndim == 2:
        return np.asarray(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    if frame.ndim == 3 and frame.shape[2] == 3:
        return frame
    if frame.ndim == 3 and frame.shape[2] == 4:
        return np.asarray(cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR), dtype=np.uint8)
    raise InputError(f"frame shape {list(frame.shape)}: expected H×W×3 BGR")


def load_manifest(path: Path | str) -> Manifest:
    """Read a manifest JSON (for `sard model inspect --manifest`)."""
    return read_manifest_file(Path(path))
