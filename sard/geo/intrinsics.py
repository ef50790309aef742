"""Pinhole intrinsics: from a field of view or from a calibration (f, principal point, distortion).

Pixel coordinates are OpenCV's: (0, 0) is the top-left corner of the top-left pixel, u grows to
the right, v grows down. Every field is an array that broadcasts over the N fixes (a CSV may
mix cameras); OpenCV distortion needs one camera, so it requires scalar intrinsics.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from sard.geo.frames import ArrayLike, BoolArray, FloatArray

if TYPE_CHECKING:
    from sard.config.camera import CameraConfig

_UNDISTORT_CRITERIA = (3, 100, 1e-10)
"""COUNT + EPS: iterate to 1e-10 px (OpenCV's default is a fixed 5 iterations)."""


def _f64(x: ArrayLike) -> FloatArray:
    return np.atleast_1d(np.asarray(x, dtype=np.float64))


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Focal lengths and principal point in pixels, image size, OpenCV distortion."""

    fx: FloatArray
    fy: FloatArray
    ppx: FloatArray
    ppy: FloatArray
    width: FloatArray
    height: FloatArray
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.distortion and any(
            a.size != 1 for a in (self.fx, self.fy, self.ppx, self.ppy, self.width, self.height)
        ):
            raise ValueError("distortion needs one camera: scalar fx, fy, ppx, ppy, width, height")
        if len(self.distortion) not in (0, 4, 5, 8, 12, 14):
            raise ValueError(
                f"distortion must have 4, 5, 8, 12 or 14 coefficients, got {len(self.distortion)}"
            )

    @classmethod
    def from_fov(
        cls,
        width: ArrayLike,
        height: ArrayLike,
        hfov_deg: ArrayLike,
        vfov_deg: ArrayLike,
        *,
        ppx: ArrayLike | None = None,
        ppy: ArrayLike | None = None,
        distortion: tuple[float, ...] = (),
    ) -> Intrinsics:
        """``f_x = (W/2)/tan(α/2)``, ``f_y = (H/2)/tan(β/2)``; principal point at the centre."""
        w, h = _f64(width), _f64(height)
        with np.errstate(invalid="ignore", divide="ignore"):
            fx = (w / 2) / np.tan(np.radians(_f64(hfov_deg)) / 2)
            fy = (h / 2) / np.tan(np.radians(_f64(vfov_deg)) / 2)
        return cls.from_focal(w, h, fx, fy, ppx=ppx, ppy=ppy, distortion=distortion)

    @classmethod
    def from_focal(
        cls,
        width: ArrayLike,
        height: ArrayLike,
        fx: ArrayLike,
        fy: ArrayLike,
        *,
        ppx: ArrayLike | None = None,
        ppy: ArrayLike | None = None,
        distortion: tuple[float, ...] = (),
    ) -> Intrinsics:
        """Explicit focal lengths (pixels); the principal point defaults to the image centre."""
        w, h = _f64(width), _f64(height)
        return cls(
            fx=_f64(fx),
            fy=_f64(fy),
            ppx=w / 2 if ppx is None else _f64(ppx),
            ppy=h / 2 if ppy is None else _f64(ppy),
            width=w,
            height=h,
            distortion=tuple(float(k) for k in distortion),
        )

    @classmethod
    def from_config(cls, camera: CameraConfig) -> Intrinsics:
        """The `[camera]` section: fx/fy (+ppx/ppy) when set, else hfov/vfov; its distortion."""
        dist = tuple(camera.distortion)
        if camera.fx is not None and camera.fy is not None:
            return cls.from_focal(
                camera.width, camera.height, camera.fx, camera.fy,
                ppx=camera.ppx, ppy=camera.ppy, distortion=dist,
            )  # fmt: skip
        return cls.from_fov(
            camera.width, camera.height, camera.hfov_deg, camera.vfov_deg,
            ppx=camera.ppx, ppy=camera.ppy, distortion=dist,
        )  # fmt: skip

    @property
    def hfov_deg(self) -> FloatArray:
        """Horizontal field of view implied by ``fx`` and the width (degrees)."""
        out: FloatArray = np.degrees(2 * np.arctan((self.width / 2) / self.fx))
        return out

    @property
    def vfov_deg(self) -> FloatArray:
        """Vertical field of view implied by ``fy`` and the height (degrees)."""
        out: FloatArray = np.degrees(2 * np.arctan((self.height / 2) / self.fy))
        return out

    def camera_matrix(self) -> FloatArray:
        """The 3×3 OpenCV camera matrix K (scalar intrinsics only)."""
        return np.array(
            [[self.fx[0], 0.0, self.ppx[0]], [0.0, self.fy[0], self.ppy[0]], [0.0, 0.0, 1.0]]
        )

    def normalise(self, u: ArrayLike, v: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Pixels → undistorted normalised coordinates ``((u−ppx)/f_x, (v−ppy)/f_y)``."""
        ua, va = np.broadcast_arrays(_f64(u), _f64(v))
        if not self.distortion:
            return (ua - self.ppx) / self.fx, (va - self.ppy) / self.fy
        x = np.full(ua.shape, np.nan)
        y = np.full(ua.shape, np.nan)
        ok = np.isfinite(ua) & np.isfinite(va)
        if ok.any():
            pts = np.stack([ua[ok], va[ok]], axis=-1).reshape(-1, 1, 2)
            out = cv2.undistortPoints(
                pts,
                self.camera_matrix(),
                np.asarray(self.distortion, dtype=np.float64),
                criteria=_UNDISTORT_CRITERIA,
            ).reshape(-1, 2)
            x[ok], y[ok] = out[:, 0], out[:, 1]
        return x, y

    def denormalise(self, x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Undistorted normalised coordinates → (distorted) pixels: the inverse of `normalise`."""
        xa, ya = np.broadcast_arrays(_f64(x), _f64(y))
        if not self.distortion:
            return xa * self.fx + self.ppx, ya * self.fy + self.ppy
        pts = np.stack([xa, ya, np.ones_like(xa)], axis=-1).reshape(-1, 1, 3)
        zero = np.zeros(3)
        uv, _ = cv2.projectPoints(
            pts, zero, zero, self.camera_matrix(), np.asarray(self.distortion, dtype=np.float64)
        )
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        u_px: FloatArray = uv[:, 0].reshape(xa.shape)
        v_px: FloatArray = uv[:, 1].reshape(xa.shape)
        return u_px, v_px

    def contains(self, u: ArrayLike, v: ArrayLike) -> BoolArray:
        """Whether pixels lie inside the image, edges included."""
        ua, va = _f64(u), _f64(v)
        return (ua >= 0) & (ua <= self.width) & (va >= 0) & (va <= self.height)
