"""The exact pinhole model: cast a pixel's ray into NED and meet the ground plane, or project back.

A pixel's ray in the optical frame is ``((u−ppx)/f_x, (v−ppy)/f_y, 1)`` (after undistortion);
``R_cam·OPTICAL_TO_MOUNT`` turns it into NED. The ground is the horizontal plane ``height_m``
below the camera; a ray at or above the horizon never meets it.
"""

from __future__ import annotations

import numpy as np

from sard.geo.frames import ArrayLike, BoolArray, FloatArray, Orientation
from sard.geo.intrinsics import Intrinsics

MIN_DEPRESSION_RAD = 1e-9
"""A ray must point at least this far below the horizon to meet the ground."""


def ray_directions(
    intrinsics: Intrinsics, u: ArrayLike, v: ArrayLike, orientation: Orientation
) -> FloatArray:
    """NED directions (N, 3) of the rays through pixels ``(u, v)``; not normalised (z_opt = 1)."""
    x, y = intrinsics.normalise(u, v)
    optical = np.stack(np.broadcast_arrays(x, y, np.ones_like(x)), axis=-1)
    out: FloatArray = np.einsum("nij,nj->ni", orientation.optical_to_ned, optical)
    return out


def intersect_ground(
    directions: FloatArray, height_m: ArrayLike
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """North/east (m) where rays from the camera meet the plane ``height_m`` below it.

    Returns ``(north, east, hit)``; where ``hit`` is false (ray at or above the horizon) the
    offsets are NaN.
    """
    h = np.asarray(height_m, dtype=np.float64)
    norm = np.linalg.norm(directions, axis=-1)
    dz = directions[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        hit = dz > MIN_DEPRESSION_RAD * norm
        t = np.where(hit, h / np.where(hit, dz, 1.0), np.nan)
    return directions[:, 0] * t, directions[:, 1] * t, hit


def project(
    north_m: ArrayLike,
    east_m: ArrayLike,
    down_m: ArrayLike,
    orientation: Orientation,
    intrinsics: Intrinsics,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Pixels ``(u, v)`` of NED points relative to the camera; the inverse of the ray cast.

    Returns ``(u, v, in_front)``; points behind the camera (or on its plane) are NaN.
    """
    cols = [np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in (north_m, east_m, down_m)]
    p = np.stack(np.broadcast_arrays(*cols), axis=-1)
    r = np.broadcast_to(orientation.optical_to_ned, (len(p), 3, 3))
    optical = np.einsum("nji,nj->ni", r, p)
    z = optical[:, 2]
    in_front = z > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        zs = np.where(in_front, z, np.nan)
        u, v = intrinsics.denormalise(optical[:, 0] / zs, optical[:, 1] / zs)
    return u, v, in_front
