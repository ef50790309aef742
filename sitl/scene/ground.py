"""The ground: a procedural grass-and-dirt texture with paths, anchored at the scenario origin.

Deterministic from the seed: the same scenario always draws the same field. Texture pixel
index (i, j) covers the square whose top-left corner is ``north = N0 − j·res``,
``east = E0 + i·res`` (north up, east right), with ``N0 = +extent`` and ``E0 = −extent``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from sitl.scene.camera import FloatArray

Image = npt.NDArray[np.uint8]


@dataclass(frozen=True, slots=True)
class Ground:
    """A texture pyramid (each level half the size of the one before) and its placement."""

    levels: tuple[Image, ...]
    res_m: float
    extent_m: float

    def texture_to_ground(self, level: int = 0) -> FloatArray:
        """3×3 map from texture corner coordinates (a, b, 1) of a level to (north, east, 1)."""
        r = 2 * self.extent_m / self.levels[level].shape[1]
        return np.array([[0.0, -r, self.extent_m], [r, 0.0, -self.extent_m], [0.0, 0.0, 1.0]])


def _noise(rng: np.random.Generator, size: int, feature_px: float) -> npt.NDArray[np.float32]:
    """Smooth value noise in [0, 1] with features about ``feature_px`` texture pixels wide."""
    cells = max(2, math.ceil(size / max(feature_px, 1.0)) + 1)
    small = rng.random((cells, cells), dtype=np.float32)
    out = cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC)
    return np.asarray(np.clip(out, 0.0, 1.0), dtype=np.float32)


def _fbm(
    rng: np.random.Generator, size: int, res: float, features_m: list[float]
) -> npt.NDArray[np.float32]:
    acc = np.zeros((size, size), np.float32)
    total = 0.0
    for i, f in enumerate(features_m):
        w = 0.55**i
        acc += w * _noise(rng, size, f / res)
        total += w
    return acc / total


def make_ground(seed: int, extent_m: float, res_m: float, max_px: int = 4096) -> Ground:
    """Grass with lush and dry areas, bare-dirt patches and two or three worn paths.

    Colours are composed on a 4× coarser grid (their features are metres wide) and enlarged;
    only the grain is made at full resolution, which keeps a 4096² field to about a second.
    """
    res = max(res_m, 2 * extent_m / max_px)
    size = max(16, math.ceil(2 * extent_m / res))
    coarse = max(8, size // 4)
    cres = 2 * extent_m / coarse
    rng = np.random.default_rng(seed)
    lush = np.array([45, 125, 70], np.float32)  # BGR
    dry = np.array([80, 150, 140], np.float32)
    dirt = np.array([75, 105, 135], np.float32)
    mix = _fbm(rng, coarse, cres, [25.0, 8.0, 3.0])[..., None]
    img = lush * (1 - mix) + dry * mix
    patches = _fbm(rng, coarse, cres, [12.0, 4.0, 1.0])
    mask = np.clip((patches - 0.62) * 8.0, 0.0, 1.0)
    paths = np.zeros((coarse, coarse), np.float32)
    for _ in range(int(rng.integers(2, 4))):
        p = rng.uniform(0.2 * coarse, 0.8 * coarse, 2)
        heading = rng.uniform(0, 2 * math.pi)
        pts = []
        for _ in range(80):
            pts.append(p.copy())
            heading += rng.normal(0, 0.2)
            p = p + (coarse / 40) * np.array([math.cos(heading), math.sin(heading)])
        cv2.polylines(paths, [np.array(pts, np.int32)], False, 1.0,
                      max(1, round(1.2 / cres)), cv2.LINE_AA)  # fmt: skip
    paths = np.asarray(cv2.GaussianBlur(paths, (0, 0), max(0.5, 0.25 / cres)), np.float32)
    mask = np.maximum(mask, paths)[..., None]
    img = img * (1 - mask) + dirt * mask
    shade = 1.0 + 0.25 * (_noise(rng, coarse, 2.0 / cres) - 0.5)
    img = cv2.resize(img * shade[..., None], (size, size), interpolation=cv2.INTER_LINEAR)
    grain = _noise(rng, size, 0.25 / res)
    fine = np.empty((size, size), np.float32)
    cv2.setRNGSeed(seed)  # cv2.randn draws from OpenCV's global generator
    cv2.randn(fine, np.zeros(1), np.ones(1))
    grain = np.asarray(cv2.addWeighted(grain, 0.35, fine, 0.06, 1.0 - 0.175), np.float32)
    out = cv2.multiply(img, cv2.merge([grain, grain, grain]))
    levels: list[Image] = [np.clip(out, 0, 255).astype(np.uint8)]
    while len(levels) < 5 and min(levels[-1].shape[:2]) > 64:
        levels.append(np.asarray(cv2.pyrDown(levels[-1]), np.uint8))
    return Ground(tuple(levels), res, size * res / 2)
