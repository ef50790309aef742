"""The paper's flat-ground, level-camera formula (equations 1–7), reproduced exactly.

``δx = u − W/2``, ``δy = −(v − H/2)``; ``s = h·tan(FOV/2)/(size/2)`` (= h/f); ``d = δ·s``;
an oblique camera first shifts the footprint centre forward, ``d_y += h·tan(90° + p)`` (p the
MAVLink gimbal pitch: 0 at nadir, h at −45°); the offset is turned by the heading ψ
(0 = north, clockwise) and converted to degrees with the circumference C = 40,075,000 m.
It ignores roll, lens distortion and the tilt of the image plane (hence its oblique error).
"""

from __future__ import annotations

import numpy as np

from sard.geo.frames import ArrayLike, FloatArray

EARTH_CIRCUMFERENCE_M = 40_075_000.0
"""The paper's C: metres per 360° of latitude (and of longitude at the equator)."""


def paper_offsets(
    alt_m: ArrayLike,
    x_norm: ArrayLike,
    y_norm: ArrayLike,
    heading_deg: ArrayLike,
    gimbal_pitch_deg: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """North/east offsets (m) of the target from the camera.

    ``x_norm = (u − W/2)/f_x`` and ``y_norm = (v − H/2)/f_y`` are normalised pixel
    coordinates (so ``x_norm·h = δx·s_x`` of the paper).
    """
    h = np.asarray(alt_m, dtype=np.float64)
    d_x = h * np.asarray(x_norm, dtype=np.float64)
    d_y = -h * np.asarray(y_norm, dtype=np.float64)
    d_y = d_y + h * np.tan(np.radians(90.0 + np.asarray(gimbal_pitch_deg, dtype=np.float64)))
    psi = np.radians(np.asarray(heading_deg, dtype=np.float64))
    north = -d_x * np.sin(psi) + d_y * np.cos(psi)
    east = d_x * np.cos(psi) + d_y * np.sin(psi)
    return np.atleast_1d(north), np.atleast_1d(east)


def paper_latlon(
    lat_deg: ArrayLike, lon_deg: ArrayLike, north_m: ArrayLike, east_m: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """The paper's conversion: ``Δφ = north/C·360``, ``Δλ = east/(C·cos φ)·360``."""
    lat = np.asarray(lat_deg, dtype=np.float64)
    lon = np.asarray(lon_deg, dtype=np.float64)
    d_lat = np.asarray(north_m, dtype=np.float64) / EARTH_CIRCUMFERENCE_M * 360.0
    d_lon = (
        np.asarray(east_m, dtype=np.float64)
        / (EARTH_CIRCUMFERENCE_M * np.cos(np.radians(lat)))
        * 360.0
    )
    return np.atleast_1d(lat + d_lat), np.atleast_1d(lon + d_lon)
