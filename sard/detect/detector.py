"""The person detector: one ONNX Runtime session, a manifest, tiling, and ``detect()``.

``Detector.load(path)`` opens the session (`sard.detect.session`: the manifest, the hash, the
execution providers, the graph adapted in memory) and runs one warm-up pass at the chosen input
size, so that a size the model refuses or an output that does not fit the head fails at load
time (``ModelError``), not on the first frame. ``detect()`` is thread-safe: the session is
shared (onnxruntime releases the GIL) and each thread gets its own letterbox buffers.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import onnxruntime as ort
import structlog

from sard.config.detect import DEFAULT_PROVIDERS, DetectConfig, Merge
from sard.detect import session as sessions
from sard.detect.heads import (
    Candidates,
    FloatArray,
    decode_ultralytics,
    decode_yolov5,
    decode_yolox,
)
from sard.detect.manifest import Manifest, sha256_file
from sard.detect.operating import InForce, Source, given_sources, resolve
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


_DEFAULT = DetectConfig()


@dataclass(frozen=True, slots=True)
class Settings:
    """Per-detector knobs: the `[detect]` keys that shape each frame's detection, under the
    config's own names, types and defaults (`from_config` copies them by name), without the
    load-time keys (model, manifest, input size, threads, providers)."""

    conf: float = _DEFAULT.conf
    iou: float = _DEFAULT.iou
    tiling: str = _DEFAULT.tiling
    tile_overlap: float = _DEFAULT.tile_overlap
    max_tiles: int = _DEFAULT.max_tiles
    full_frame_pass: bool = _DEFAULT.full_frame_pass
    min_person_px: float = _DEFAULT.min_person_px
    max_detections: int = _DEFAULT.max_detections
    tile_merge: Merge = _DEFAULT.tile_merge
    merge_threshold: float = _DEFAULT.merge_threshold
    rect: bool = _DEFAULT.rect
    uint8_input: bool = _DEFAULT.uint8_input

    @classmethod
    def from_config(cls, cfg: DetectConfig) -> Settings:
        return cls(**{f.name: getattr(cfg, f.name) for f in fields(cls)})


def model_label(path: Path, sha256: str) -> str:
    """See `Detector.label` (whitespace in the stem becomes ``_``: the label is two words)."""
    return f"{'_'.join(path.stem.split())} sha256:{sha256[:12]}"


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
    point: InForce = field(default_factory=lambda: InForce({}, {}))
    """The operating point in force and where each value came from (`sard.detect.operating`)."""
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
        providers: Sequence[str] = DEFAULT_PROVIDERS,
        warm_up: bool = True,
        frame_size: tuple[int, int] | None = None,
        given: Mapping[str, Source] | None = None,
    ) -> Detector:
        """Open ``path`` on ``providers`` (`sard.detect.session`) and warm it up at the input
        shapes frames of ``frame_size`` = (width, height) will have (default: the square);
        every failure is a one-line `ModelError`. ``warm_up=False`` only opens it (manifest,
        providers, input size): what `sard check` asks of a model without running it.

        The manifest's operating point replaces every setting not in ``given`` (the keys the
        user set, by source: `from_config` passes them); without ``given``, ``settings`` when
        passed are all taken as given, and ``input_size`` when not None."""
        path = Path(path)
        if not path.is_file():
            raise ModelError(f"{path}: no such model file")
        if given is None:
            keys = {f.name for f in fields(Settings)} if settings else set()
            if input_size is not None:
                keys.add("input_size")
            given = dict.fromkeys(keys, "config")
        settings = settings or Settings()
        digest = sha256_file(path)
        opened = sessions.open_model(
            path,
            sessions.session_options(threads),
            digest=digest,
            explicit=Path(manifest) if manifest is not None else None,
            uint8=settings.uint8_input,
            providers=providers,
        )
        man, uint8 = opened.manifest, opened.uint8_input
        name, dim_h, dim_w = sessions.input_dims(opened.session, man.input_name, uint8)
        size, free = sessions.input_size(path, man, dim_h, dim_w, input_size)
        filled, point = resolve(dataclasses.asdict(settings), man, given, size)
        settings = dataclasses.replace(settings, **filled)
        det = cls(path, man, opened.source, digest, opened.session, name, size, settings,
                  free, uint8, opened.output_transposed, point)  # fmt: skip
        if not warm_up:
            return det
        det._warm_up(frame_size)
        log.info(
            "detector_loaded",
            model=str(path),
            manifest=opened.source,
            head=man.head,
            input_size=size,
            threads=threads,
            providers=opened.session.get_providers(),
            uint8_input=uint8,
            output_transposed=opened.output_transposed,
            operating_point=point.describe(),
        )
        return det

    @classmethod
    def from_config(
        cls,
        cfg: DetectConfig,
        kind: str = "rgb",
        *,
        warm_up: bool = True,
        frame_size: tuple[int, int] | None = None,
        cli: Collection[str] = (),
    ) -> Detector:
        """The detector the `[detect]` section describes (model via `resolve_model`, whose
        last resort is the project's model for the camera ``kind``), at the manifest's
        operating point where ``cfg`` sets no value (``cli``: the keys set by flags)."""
        return cls.load(
            resolve_model(cfg.model, kind),
            manifest=cfg.manifest,
            input_size=cfg.input_size,
            threads=cfg.threads,
            settings=Settings.from_config(cfg),
            providers=cfg.providers,
            warm_up=warm_up,
            frame_size=frame_size,
            given=given_sources(cfg, cli),
        )

    def blank(self, shape: tuple[int, int] | None = None) -> InputArray:
        """A zero input of ``shape`` = (width, height) (default: square) in this session's
        layout."""
        in_w, in_h = shape or (self.input_size, self.input_size)
        if self.uint8_input:
            return np.zeros((1, in_h, in_w, 3), np.uint8)
        return np.zeros((1, 3, in_h, in_w), np.float32)

    def warm_shapes(self, frame_size: tuple[int, int] | None) -> list[tuple[int, int]]:
        """The distinct input shapes of a frame of ``frame_size``'s passes (the full frame and
        a fixed grid's tiles; ``auto`` tiling decides in flight), the square without a size.
        ONNX Runtime plans and allocates per shape: a warm-up at the square leaves that work
        to the first rectangular frame."""
        if frame_size is None:
            return [(self.input_size, self.input_size)]
        width, height = frame_size
        s = self.settings
        tp = plan(s.tiling, width, height, self.input_size, overlap=s.tile_overlap,
                  full_frame=s.full_frame_pass, max_tiles=s.max_tiles)  # fmt: skip
        windows = [(0, 0, width, height), *tp.tiles]
        return list(dict.fromkeys(self.input_shape(x1 - x0, y1 - y0) for x0, y0, x1, y1 in windows))

    def _warm_up(self, frame_size: tuple[int, int] | None = None) -> None:
        for shape in self.warm_shapes(frame_size):
            try:
                out = self.run(self.blank(shape))
            except ModelError:
                raise
            except Exception as err:
                reason = str(err).strip().splitlines()[0][:200]
                raise ModelError(
                    f"{self.path}: input {shape[0]}x{shape[1]} refused by the model: {reason}"
                ) from err
            self.decode(out, 2.0, shape)  # checks the output layout against the head, classes

    @property
    def label(self) -> str:
        """``NAME sha256:PREFIX`` (file stem, first 12 hex digits): which model an alert came
        from, short enough for a log line and exact enough to find the file (`sard model`)."""
        return model_label(self.path, self.sha256)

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
            overlap=s.tile_overlap,
            full_frame=s.full_frame_pass,
        )
        if max_passes is not None:
            tp = cap_passes(tp, max_passes, width, height, overlap=s.tile_overlap)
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
                parts.append(nms(cands, s.iou, s.max_detections))
        merged = concat(parts)
        if len(parts) > 1:
            merged = (
                nmm(merged, s.merge_threshold, s.max_detections)
                if s.tile_merge == "nmm"
                else nms(merged, s.iou, s.max_detections)
            )
        dets = to_detections(clip(merged, width, height))[: s.max_detections]
        elapsed = time.perf_counter() - t0
        log.debug(
            "detect_frame",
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
