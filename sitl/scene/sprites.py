"""Procedural RGBA sprites (BGRA, OpenCV's channel order) of persons and distractors.

Each sprite is drawn at 2× with anti-aliased primitives and reduced with area averaging, and
carries its physical size so that the renderer can map it onto a quad in the world:

* billboards (standing and sitting persons, bags): a front view whose bottom-centre touches
  the ground;
* flat sprites (lying persons, rocks, shadows, the top of a head and shoulders): a top view
  laid on a horizontal plane, centred on the object; the sprite's up is the object's heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from sitl.scene.spec import RGB, Distractor, Person

Image = npt.NDArray[np.uint8]
PX_PER_M = 120.0
"""Sprite resolution (before the 2× supersampling): 1.75 m → 210 px."""


@dataclass(frozen=True, slots=True)
class Sprite:
    """A BGRA image with premultiplied colour, and its size on the ground (metres)."""

    bgra: npt.NDArray[np.float32]
    """H×W×4 float32: colour already multiplied by alpha (0–255), alpha in 0–1."""
    width_m: float
    height_m: float


def _bgr(c: RGB, k: float = 1.0) -> tuple[float, float, float]:
    return (min(255.0, c[2] * k), min(255.0, c[1] * k), min(255.0, c[0] * k))


class _Canvas:
    """A 2× supersampled BGRA drawing surface in metres (origin top-left, y down)."""

    def __init__(self, width_m: float, height_m: float) -> None:
        self.s = 2 * PX_PER_M
        self.w_m, self.h_m = width_m, height_m
        w, h = max(4, round(width_m * self.s)), max(4, round(height_m * self.s))
        self.img = np.zeros((h, w, 4), np.uint8)

    def _p(self, x: float, y: float) -> tuple[int, int]:
        return round(x * self.s * 16), round(y * self.s * 16)

    def ellipse(self, cx: float, cy: float, rx: float, ry: float, c: RGB, *, k: float = 1.0,
                angle: float = 0.0) -> None:  # fmt: skip
        axes = (max(1, round(rx * self.s * 16)), max(1, round(ry * self.s * 16)))
        cv2.ellipse(self.img, self._p(cx, cy), axes, angle, 0, 360, (*_bgr(c, k), 255), -1,
                    cv2.LINE_AA, 4)  # fmt: skip

    def poly(self, pts: list[tuple[float, float]], c: RGB, k: float = 1.0) -> None:
        arr = np.array([self._p(x, y) for x, y in pts], np.int32)
        cv2.fillPoly(self.img, [arr], (*_bgr(c, k), 255), cv2.LINE_AA, 4)

    def line(self, a: tuple[float, float], b: tuple[float, float], width: float, c: RGB,
             k: float = 1.0) -> None:  # fmt: skip
        cv2.line(self.img, self._p(*a), self._p(*b), (*_bgr(c, k), 255),
                 max(1, round(width * self.s)), cv2.LINE_AA, 4)  # fmt: skip

    def sprite(self, shade: str = "cylinder", shadow: bool = False) -> Sprite:
        img = self.img.astype(np.float32)
        h, w = img.shape[:2]
        if shade == "cylinder":  # rounded body: darker at the left/right edges
            x = np.linspace(-1, 1, w, dtype=np.float32)
            k = (0.72 + 0.33 * np.sqrt(np.clip(1 - x * x, 0, 1)))[None, :, None]
            img[:, :, :3] *= k
        elif shade == "dome":
            yy, xx = np.mgrid[-1 : 1 : h * 1j, -1 : 1 : w * 1j].astype(np.float32)
            img[:, :, :3] *= (0.75 + 0.3 * np.clip(1 - (xx * xx + yy * yy) * 0.6, 0, 1))[..., None]
        img = np.asarray(
            cv2.resize(img, (max(2, w // 2), max(2, h // 2)), interpolation=cv2.INTER_AREA),
            np.float32,
        )
        alpha = img[:, :, 3:4] / 255.0
        if shadow:
            alpha = cv2.GaussianBlur(alpha, (0, 0), 2.0)[..., None] * 0.5
            img[:, :, :3] = 25.0
        out = np.concatenate([np.clip(img[:, :, :3], 0, 255) * alpha, alpha], axis=2)
        return Sprite(out.astype(np.float32), self.w_m, self.h_m)


HAIRS: tuple[RGB, ...] = ((40, 28, 20), (90, 60, 30), (20, 20, 20), (160, 120, 70))


def _hair(p: Person) -> RGB:
    return HAIRS[(p.shirt[0] + p.trousers[1] + p.skin[2]) % len(HAIRS)]


def standing(p: Person) -> Sprite:
    """Front view, feet at the bottom centre."""
    h = p.size_m
    w = 0.36 * h
    c = _Canvas(w, h)
    m = w / 2
    shoe = (30, 30, 30)
    for side in (-1, 1):  # legs
        c.poly([(m + side * 0.012 * h, 0.50 * h), (m + side * 0.10 * h, 0.50 * h),
                (m + side * 0.085 * h, 0.965 * h), (m + side * 0.02 * h, 0.965 * h)],
               p.trousers)  # fmt: skip
        c.ellipse(m + side * 0.055 * h, 0.975 * h, 0.045 * h, 0.022 * h, shoe)
    for side in (-1, 1):  # arms, then hands
        c.poly([(m + side * 0.115 * h, 0.17 * h), (m + side * 0.155 * h, 0.19 * h),
                (m + side * 0.165 * h, 0.47 * h), (m + side * 0.125 * h, 0.47 * h)],
               p.shirt, 0.9)  # fmt: skip
        c.ellipse(m + side * 0.145 * h, 0.49 * h, 0.022 * h, 0.03 * h, p.skin)
    c.poly([(m - 0.14 * h, 0.17 * h), (m + 0.14 * h, 0.17 * h), (m + 0.105 * h, 0.53 * h),
            (m - 0.105 * h, 0.53 * h)], p.shirt)  # fmt: skip
    c.ellipse(m, 0.165 * h, 0.14 * h, 0.035 * h, p.shirt)  # shoulders
    c.poly([(m - 0.11 * h, 0.50 * h), (m + 0.11 * h, 0.50 * h), (m + 0.105 * h, 0.55 * h),
            (m - 0.105 * h, 0.55 * h)], p.trousers)  # fmt: skip
    c.line((m, 0.11 * h), (m, 0.15 * h), 0.035 * h, p.skin)  # neck
    c.ellipse(m, 0.068 * h, 0.052 * h, 0.064 * h, p.skin)
    c.ellipse(m, 0.045 * h, 0.054 * h, 0.042 * h, _hair(p))
    return c.sprite()


def sitting(p: Person) -> Sprite:
    """Front view of a person sitting on the ground, knees up; bottom centre on the ground."""
    h = p.size_m
    w = 0.58 * h
    c = _Canvas(w, h)
    m = w / 2
    for side in (-1, 1):  # shins and feet in front
        c.poly([(m + side * 0.03 * h, 0.62 * h), (m + side * 0.17 * h, 0.62 * h),
                (m + side * 0.16 * h, 0.96 * h), (m + side * 0.05 * h, 0.96 * h)],
               p.trousers, 0.85)  # fmt: skip
        c.ellipse(m + side * 0.11 * h, 0.965 * h, 0.075 * h, 0.032 * h, (30, 30, 30))
    c.poly([(m - 0.2 * h, 0.26 * h), (m + 0.2 * h, 0.26 * h), (m + 0.17 * h, 0.82 * h),
            (m - 0.17 * h, 0.82 * h)], p.shirt)  # fmt: skip
    c.ellipse(m, 0.26 * h, 0.2 * h, 0.05 * h, p.shirt)
    for side in (-1, 1):  # knees, arms resting on them, hands
        c.ellipse(m + side * 0.1 * h, 0.6 * h, 0.1 * h, 0.075 * h, p.trousers)
        c.poly([(m + side * 0.17 * h, 0.28 * h), (m + side * 0.24 * h, 0.31 * h),
                (m + side * 0.16 * h, 0.58 * h), (m + side * 0.1 * h, 0.56 * h)],
               p.shirt, 0.9)  # fmt: skip
        c.ellipse(m + side * 0.11 * h, 0.57 * h, 0.035 * h, 0.035 * h, p.skin)
    c.line((m, 0.17 * h), (m, 0.24 * h), 0.06 * h, p.skin)
    c.ellipse(m, 0.12 * h, 0.085 * h, 0.105 * h, p.skin)
    c.ellipse(m, 0.08 * h, 0.088 * h, 0.07 * h, _hair(p))
    return c.sprite()


def lying(p: Person) -> Sprite:
    """Top view of a person lying on the back, head at the top of the sprite."""
    h = p.size_m
    w = 0.34 * h
    c = _Canvas(w, h)
    m = w / 2
    for side in (-1, 1):
        c.poly([(m + side * 0.015 * h, 0.50 * h), (m + side * 0.1 * h, 0.50 * h),
                (m + side * 0.085 * h, 0.95 * h), (m + side * 0.025 * h, 0.95 * h)],
               p.trousers)  # fmt: skip
        c.ellipse(m + side * 0.06 * h, 0.965 * h, 0.03 * h, 0.035 * h, (30, 30, 30))
        c.poly([(m + side * 0.12 * h, 0.17 * h), (m + side * 0.16 * h, 0.19 * h),
                (m + side * 0.155 * h, 0.47 * h), (m + side * 0.12 * h, 0.47 * h)],
               p.shirt, 0.85)  # fmt: skip
        c.ellipse(m + side * 0.138 * h, 0.49 * h, 0.02 * h, 0.028 * h, p.skin)
    c.poly([(m - 0.13 * h, 0.16 * h), (m + 0.13 * h, 0.16 * h), (m + 0.11 * h, 0.53 * h),
            (m - 0.11 * h, 0.53 * h)], p.shirt)  # fmt: skip
    c.ellipse(m, 0.07 * h, 0.058 * h, 0.066 * h, _hair(p))
    c.ellipse(m, 0.078 * h, 0.047 * h, 0.055 * h, p.skin)
    return c.sprite()


def head_top(p: Person) -> Sprite:
    """Top view of the head and shoulders (for steep views of an upright person)."""
    w, d = 0.46 * p.size_m / 1.75, 0.26 * p.size_m / 1.75
    c = _Canvas(w, d)
    c.ellipse(w / 2, d / 2, w / 2 * 0.98, d / 2 * 0.9, p.shirt)
    c.ellipse(w / 2, d / 2, d * 0.36, d * 0.42, _hair(p))
    return c.sprite("dome")


def person_shadow(height_m: float, length_m: float) -> Sprite:
    """A soft person-shaped shadow on the ground, feet at the bottom of the sprite."""
    w = 0.36 * height_m
    c = _Canvas(w, length_m)
    m = w / 2
    k = length_m / height_m
    c.poly([(m - 0.1 * w, length_m), (m + 0.1 * w, length_m), (m + 0.3 * w, 0.5 * length_m),
            (m + 0.38 * w, 0.17 * length_m), (m - 0.38 * w, 0.17 * length_m),
            (m - 0.3 * w, 0.5 * length_m)], (0, 0, 0))  # fmt: skip
    c.ellipse(m, 0.07 * length_m, 0.14 * w, 0.065 * length_m * max(1.0, 1 / k), (0, 0, 0))
    return c.sprite("none", shadow=True)


def bag(d: Distractor) -> Sprite:
    """A backpack seen from the front, standing on the ground."""
    h = d.size_m
    w = 0.75 * h
    c = _Canvas(w, h)
    c.poly([(0.1 * w, 0.18 * h), (0.9 * w, 0.18 * h), (0.97 * w, 0.98 * h), (0.03 * w, 0.98 * h)],
           d.colour)  # fmt: skip
    c.ellipse(w / 2, 0.2 * h, 0.4 * w, 0.16 * h, d.colour)
    c.poly([(0.2 * w, 0.55 * h), (0.8 * w, 0.55 * h), (0.82 * w, 0.9 * h), (0.18 * w, 0.9 * h)],
           d.colour, 0.75)  # fmt: skip
    c.line((0.35 * w, 0.05 * h), (0.65 * w, 0.05 * h), 0.04 * h, d.colour, 0.6)
    return c.sprite()


def rock(d: Distractor, seed: int) -> Sprite:
    """A grey, irregular stone seen from above."""
    rng = np.random.default_rng(seed)
    s = d.size_m
    c = _Canvas(s, s)
    n = 11
    ang = np.sort(rng.uniform(0, 2 * math.pi, n))
    rad = s / 2 * rng.uniform(0.65, 0.98, n)
    pts = [
        (s / 2 + r * math.cos(a), s / 2 + r * math.sin(a)) for a, r in zip(ang, rad, strict=True)
    ]
    c.poly(pts, d.colour if d.colour != (70, 80, 40) else (128, 124, 118))
    return c.sprite("dome")
