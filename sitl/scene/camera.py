"""The scene camera: a pinhole written independently of `sard.geo`, so the two check each other.

Conventions (the same as `sard.geo` and the fake autopilot, derived here from scratch):

* World: a local NED frame (north, east, down, metres) at the scenario's origin; the ground is
  the plane ``down = 0`` (the home elevation).
* Gimbal angles are in the **earth frame** (MAVLink gimbal protocol v2): yaw 0 = north,
  clockwise; pitch 0 = horizontal, −90 = straight down (nadir); roll positive = the image's
  right side tilts down.
* Optical frame: x = image right, y = image down, z = boresight.
* Pixels: (0, 0) is the top-left *corner* of the top-left pixel; pixel index (i, j) has its
  centre at (i + 0.5, j + 0.5). `cv2.warpPerspective` indexes pixel centres, so homographies
  are shifted by half a pixel where they meet OpenCV (`to_index_homography`).

The rotation is built from its basis vectors (boresight, right, image-down) instead of a
product of elementary rotations, so that a convention slip in either implementation shows up
as a disagreement in the tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SceneCamera:
    """Image size and field of view; focal lengths follow ``f = (size/2)/tan(fov/2)``."""

    width: int = 1920
    height: int = 1080
    hfov_deg: float = 76.0
    vfov_deg: float = 49.0

    @property
    def fx(self) -> float:
        return (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def fy(self) -> float:
        return (self.height / 2) / math.tan(math.radians(self.vfov_deg) / 2)

    @property
    def k(self) -> FloatArray:
        """The 3×3 camera matrix (corner pixel convention)."""
        return np.array(
            [[self.fx, 0.0, self.width / 2], [0.0, self.fy, self.height / 2], [0.0, 0.0, 1.0]]
        )


def camera_axes(yaw_deg: float, pitch_deg: float, roll_deg: float = 0.0) -> FloatArray:
    """World → optical rotation: rows are the image-right, image-down and boresight axes in NED.

    Boresight ``f = (cos p·cos y, cos p·sin y, −sin p)``; before roll, right is the horizontal
    ``(−sin y, cos y, 0)`` and image-down is ``f × right``; roll turns right towards down.
    """
    y, p, r = (math.radians(a) for a in (yaw_deg, pitch_deg, roll_deg))
    fwd = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), -math.sin(p)])
    right0 = np.array([-math.sin(y), math.cos(y), 0.0])
    down0 = np.cross(fwd, right0)
    right = math.cos(r) * right0 + math.sin(r) * down0
    down = -math.sin(r) * right0 + math.cos(r) * down0
    return np.stack([right, down, fwd])


@dataclass(frozen=True, slots=True)
class View:
    """One camera pose in the scene: position (NED from the origin, m) and world → optical axes."""

    camera: SceneCamera
    position: FloatArray
    """(north, east, down) of the camera; down is −altitude above the origin."""
    axes: FloatArray
    slope: tuple[float, float] = (0.0, 0.0)
    """The ground plane through the origin: height = slope[0]·north + slope[1]·east."""

    def to_optical(self, points_ned: npt.ArrayLike) -> FloatArray:
        """(N, 3) world points → (N, 3) optical coordinates (z = depth along the boresight)."""
        p = np.asarray(points_ned, dtype=np.float64).reshape(-1, 3) - self.position
        out: FloatArray = p @ self.axes.T
        return out

    def project(self, points_ned: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(N, 2) pixels (corner convention) and (N,) depths; NaN pixels behind the camera."""
        opt = self.to_optical(points_ned)
        z = opt[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            zs = np.where(z > 1e-6, z, np.nan)
            u = self.camera.fx * opt[:, 0] / zs + self.camera.width / 2
            v = self.camera.fy * opt[:, 1] / zs + self.camera.height / 2
        return np.stack([u, v], axis=1), z

    def ground_point(self, u: float, v: float) -> tuple[float, float] | None:
        """(north, east) where the ray through pixel (u, v) meets the ground; None above it."""
        cam = self.camera
        ray_opt = np.array([(u - cam.width / 2) / cam.fx, (v - cam.height / 2) / cam.fy, 1.0])
        ray = self.axes.T @ ray_opt
        sn, se = self.slope
        p = self.position
        towards = ray[2] + sn * ray[0] + se * ray[1]  # the ray's closing rate on the plane
        if towards <= 1e-9:
            return None
        s = -(p[2] + sn * p[0] + se * p[1]) / towards
        return float(p[0] + s * ray[0]), float(p[1] + s * ray[1])

    def ground_homography(self) -> FloatArray:
        """3×3 map from ground (north, east, 1) to pixels (corner convention)."""
        a = self.axes
        sn, se = self.slope
        m = np.column_stack([a[:, 0] - sn * a[:, 2], a[:, 1] - se * a[:, 2], -a @ self.position])
        out: FloatArray = self.camera.k @ m
        return out

    def ray_down_plane(self) -> FloatArray:
        """Coefficients (a, b, c): the ray through (u, v) points below the horizon when
        ``a·u + b·v + c > 0`` (its NED down component, up to a positive factor)."""
        kinv = np.linalg.inv(self.camera.k)
        out: FloatArray = (self.axes.T @ kinv)[2]
        return out


def to_index_homography(h_corner: FloatArray) -> FloatArray:
    """A homography between corner-convention pixels, re-expressed for OpenCV pixel indices
    (source and destination both shifted by half a pixel)."""
    shift = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
    unshift = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]])
    out: FloatArray = unshift @ h_corner @ shift
    return out
