"""Letterboxing into a reused input buffer: NCHW float32, or the frame's own uint8 NHWC BGR.

The letterbox scales the frame to fit the model input keeping its aspect ratio and pads the
rest with the manifest's grey; ``Geometry`` maps boxes back to source pixels. Buffers are kept
between calls (one ``Letterboxer`` per thread): when consecutive frames share a geometry only
the image area is rewritten, so steady-state preprocessing allocates nothing but OpenCV's
resize temporaries. With ``uint8=True`` (a model adapted by `sard.detect.graph_input`) the
resize writes straight into the buffer and the model converts; the float layout stays for
models that cannot be adapted and for quantization's calibration, which feeds the file itself.

The float conversion is split into row bands converted side by side (numpy releases the GIL),
as ``session.run`` spreads its own work over the same cores; when the resize is an odd-integer
shrink the bands read the sampled source pixels straight from the frame, with no resized copy.
"""

from __future__ import annotations

import itertools
import os
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from functools import partial
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from sard.detect.manifest import Manifest

FloatArray = npt.NDArray[np.float32]
ImageArray = npt.NDArray[np.uint8]
InputArray = FloatArray | ImageArray
"""What a session is fed: the float NCHW blob or the uint8 NHWC one."""

MAX_BANDS = max(1, min(4, os.cpu_count() or 1))
"""Row bands of the float conversion by default: one per core, at most four."""
MIN_BAND_PIXELS = 50_000
"""A band smaller than this costs more to hand to a thread than it saves."""
CALLER_SHARE = 1.5
"""Rows the calling thread converts, relative to one helper's: it starts at once, a helper
only when woken (about 0.1 ms later here): 60/40 for two bands beat 50/50 by 0.09 ms per frame
(`benchmarks/detect_bench.py bands`, docs/detection.md)."""
HELPER_IDLE_S = 1.0
"""A band helper thread exits after this long without work: an idle process keeps none."""


class _BandHelpers:
    """Threads that convert row bands beside the caller; started on demand, each leaves after
    `HELPER_IDLE_S` idle (a pool that lived as long as the process would outlive the
    detector that used it)."""

    def __init__(self, size: int) -> None:
        self._size = size
        self._tasks: queue.SimpleQueue[tuple[Callable[[], None], Future[None]]] = (
            queue.SimpleQueue()
        )
        self._lock = threading.Lock()
        self._alive = 0

    def submit(self, fn: Callable[[], None]) -> Future[None]:
        done: Future[None] = Future()
        with self._lock:
            self._tasks.put((fn, done))
            if self._alive < self._size:
                self._alive += 1
                threading.Thread(target=self._work, name="sard-letterbox", daemon=True).start()
        return done

    def _work(self) -> None:
        while True:
            try:
                fn, done = self._tasks.get(timeout=HELPER_IDLE_S)
            except queue.Empty:
                with self._lock:  # submit() puts under the lock: empty here means no work
                    if self._tasks.empty():
                        self._alive -= 1
                        return
                continue
            try:
                fn()
            except BaseException as err:  # handed to the caller through result()
                done.set_exception(err)
            else:
                done.set_result(None)


_helpers = _BandHelpers(max(1, MAX_BANDS - 1))


@dataclass(frozen=True, slots=True)
class Geometry:
    """Source → model-input mapping: ``input = (source - origin) * scale + pad``."""

    scale: float
    pad_x: int
    pad_y: int
    origin_x: int = 0
    origin_y: int = 0

    def to_source(self, boxes: FloatArray) -> FloatArray:
        """Map ``[K, 4]`` xyxy boxes in input pixels to source pixels (in place, returned)."""
        boxes[:, (0, 2)] -= self.pad_x
        boxes[:, (1, 3)] -= self.pad_y
        boxes /= self.scale
        boxes[:, (0, 2)] += self.origin_x
        boxes[:, (1, 3)] += self.origin_y
        return boxes


def fit(
    src_w: int, src_h: int, in_w: int, in_h: int, centred: bool
) -> tuple[float, int, int, int, int]:
    """Scale, resized size and pad offsets of a letterbox: ``(scale, w, h, pad_x, pad_y)``."""
    scale = min(in_w / src_w, in_h / src_h)
    w = max(1, min(in_w, round(src_w * scale)))
    h = max(1, min(in_h, round(src_h * scale)))
    if centred:
        return scale, w, h, (in_w - w) // 2, (in_h - h) // 2
    return scale, w, h, 0, 0


def interpolation(src_w: int, src_h: int, w: int, h: int) -> int:
    """OpenCV's bilinear resize, or a cheaper call that gives the same pixels.

    Shrinking by an odd integer factor k on both axes puts every bilinear sample exactly on a
    source pixel centre (x_src = k·x + (k−1)/2), so ``INTER_NEAREST_EXACT`` returns the
    identical image while reading only the rows it keeps: 1920×1080 → 640×360 (the default
    camera at the default input) costs 0.29–0.49 ms instead of 0.66–1.14
    (`benchmarks/detect_bench.py resize`, docs/detection.md)."""
    kx, rx = divmod(src_w, w)
    ky, ry = divmod(src_h, h)
    if rx == 0 and ry == 0 and kx % 2 == 1 and ky % 2 == 1:
        return cv2.INTER_NEAREST_EXACT
    return cv2.INTER_LINEAR


def subsampled(image: ImageArray, w: int, h: int) -> ImageArray | None:
    """The pixels an exact odd-integer shrink to ``w``×``h`` keeps, as a strided view of
    ``image`` (sample of output x: ``k·x + (k−1)/2``), or None when the shrink is not one."""
    src_h, src_w = image.shape[:2]
    if interpolation(src_w, src_h, w, h) != cv2.INTER_NEAREST_EXACT:
        return None
    kx, ky = src_w // w, src_h // h
    return image[ky // 2 :: ky, kx // 2 :: kx]


class Letterboxer:
    """Turns BGR ``uint8`` frames (or tile views of them) into the model's input tensor."""

    def __init__(
        self,
        manifest: Manifest,
        in_w: int,
        in_h: int,
        *,
        uint8: bool = False,
        bands: int | None = None,
    ) -> None:
        """``bands``: row bands of the float conversion (default: one per core, each at
        least `MIN_BAND_PIXELS`)."""
        self.in_w, self.in_h = in_w, in_h
        self.uint8 = uint8
        self._bands = bands
        self._centred = manifest.letterbox == "center"
        self._mult = np.float32(1.0 / 255.0 if manifest.scale == "div255" else 1.0)
        self._pad = np.float32(manifest.pad_value) * self._mult
        self._pad_u8 = np.uint8(manifest.pad_value)
        # Output channel c reads source (BGR) channel _src[c].
        self._src = (2, 1, 0) if manifest.channel_order == "rgb" else (0, 1, 2)
        self.blob: InputArray = (
            np.full((1, in_h, in_w, 3), self._pad_u8, dtype=np.uint8)
            if uint8
            else np.full((1, 3, in_h, in_w), self._pad, dtype=np.float32)
        )
        self._resized: ImageArray | None = None
        self._last: tuple[int, int, int, int] | None = None

    def __call__(
        self, image: ImageArray, origin: tuple[int, int] = (0, 0)
    ) -> tuple[InputArray, Geometry]:
        """Fill the reused blob from ``image``; the blob is overwritten by the next call."""
        src_h, src_w = image.shape[:2]
        scale, w, h, pad_x, pad_y = fit(src_w, src_h, self.in_w, self.in_h, self._centred)
        key = (w, h, pad_x, pad_y)
        if key != self._last:
            self.blob.fill(self._pad_u8 if self.uint8 else self._pad)
            self._resized = np.empty((h, w, 3), dtype=np.uint8)
            self._last = key
        geometry = Geometry(scale, pad_x, pad_y, origin[0], origin[1])
        same = (w, h) == (src_w, src_h)
        if self.uint8:
            area_u8 = cast(ImageArray, self.blob[0, pad_y : pad_y + h, pad_x : pad_x + w])
            if same:
                np.copyto(area_u8, image)
            elif area_u8.flags.c_contiguous:  # padding above/below only: resize in place
                self._resize(image, area_u8)
            else:  # OpenCV would allocate a new array for a strided dst: resize, then copy
                np.copyto(area_u8, self._resize(image))
            return self.blob, geometry
        source = image if same else subsampled(image, w, h)
        if source is None:
            source = self._resize(image)
        blob = cast(FloatArray, self.blob)
        self._convert(source, blob[0, :, pad_y : pad_y + h, pad_x : pad_x + w])
        return self.blob, geometry

    def _convert(self, source: ImageArray, area: FloatArray) -> None:
        """``source`` (H×W×3 BGR, any strides) into the float planes of ``area`` [3, H, W],
        in row bands side by side."""
        h, w = source.shape[:2]
        n = self._bands if self._bands is not None else min(MAX_BANDS, h * w // MIN_BAND_PIXELS)
        n = max(1, min(n, h))
        if n == 1:
            self._convert_rows(source, area, 0, h)
            return
        weights = CALLER_SHARE + n - 1
        edges = [0] + [round(h * (CALLER_SHARE + i) / weights) for i in range(n - 1)] + [h]
        first, *others = [(a, b) for a, b in itertools.pairwise(edges) if b > a]
        rest = [_helpers.submit(partial(self._convert_rows, source, area, a, b)) for a, b in others]
        try:
            self._convert_rows(source, area, *first)
        finally:
            for band in rest:
                band.result()

    def _convert_rows(self, source: ImageArray, area: FloatArray, r0: int, r1: int) -> None:
        band = source[r0:r1]
        if band.strides[1:] == (3, 1):
            # cv2.split gives contiguous planes; a contiguous uint8 → float32 pass is ~2x
            # faster than reading the interleaved channels with a stride of 3.
            planes = cast(tuple[ImageArray, ...], tuple(cv2.split(band)))
        else:  # a subsampled view: one strided pass beats copying it first
            planes = tuple(band[..., c] for c in range(3))
        for c, s in enumerate(self._src):
            if self._mult == 1.0:
                np.copyto(area[c, r0:r1], planes[s], casting="unsafe")
            else:
                np.multiply(planes[s], self._mult, out=area[c, r0:r1], casting="unsafe")

    def _resize(self, image: ImageArray, dst: ImageArray | None = None) -> ImageArray:
        """``image`` resized into ``dst`` (default: the reused buffer of this geometry)."""
        out = self._resized if dst is None else dst
        assert out is not None
        h, w = out.shape[:2]
        how = interpolation(image.shape[1], image.shape[0], w, h)
        cv2.resize(image, (w, h), dst=out, interpolation=how)
        return out
