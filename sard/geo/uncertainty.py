"""First-order propagation of input noise to a horizontal covariance per fix.

Inputs and their 1-σ (`NoiseModel`, defaults = `[geo]`'s): GPS horizontal position (each
axis), height above ground, heading (a turn about down), the camera's pointing about its right
(pitch) and forward (roll) axes — whatever the source, vehicle or gimbal — and the anchor pixel
(each axis). The fix is a smooth function of them away from the horizon, so its covariance is
``J·diag(σ²)·Jᵀ`` with the Jacobian J written out analytically for the ray cast (and by
central differences for the paper's formula). ``sigma_m`` is the 1-σ of the major axis.
`timing_covariance` adds what an uncertain frame time costs (speed and turn rate × its σ).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sard.geo.frames import FloatArray
from sard.geo.paper import paper_offsets

if TYPE_CHECKING:
    from sard.config.geo import GeoConfig


@dataclass(frozen=True, slots=True)
class NoiseModel:
    """1-σ input noise; the defaults are `[geo]`'s documented defaults."""

    sigma_gps_m: float = 1.5
    sigma_alt_m: float = 0.5
    sigma_heading_deg: float = 2.0
    sigma_attitude_deg: float = 1.0
    sigma_pixel_px: float = 3.0

    @classmethod
    def from_config(cls, geo: GeoConfig) -> NoiseModel:
        """The `[geo]` section's sigma_* fields."""
        return cls(
            sigma_gps_m=geo.sigma_gps_m,
            sigma_alt_m=geo.sigma_alt_m,
            sigma_heading_deg=geo.sigma_heading_deg,
            sigma_attitude_deg=geo.sigma_attitude_deg,
            sigma_pixel_px=geo.sigma_pixel_px,
        )


def _ground_jacobian(d: FloatArray, dd: FloatArray, h: FloatArray) -> FloatArray:
    """∂(north, east) for a change ``dd`` of the ray direction ``d`` (plane ``h`` below): (N, 2)."""
    dz = d[:, 2]
    scale = h / (dz * dz)
    return np.stack(
        [
            scale * (dd[:, 0] * dz - d[:, 0] * dd[:, 2]),
            scale * (dd[:, 1] * dz - d[:, 1] * dd[:, 2]),
        ],
        axis=-1,
    )


def _outer_sum(columns: list[tuple[FloatArray, float]], n: int, sigma_gps_m: float) -> FloatArray:
    cov = np.zeros((n, 2, 2))
    cov[:, 0, 0] = cov[:, 1, 1] = sigma_gps_m**2
    for j, sigma in columns:
        cov += sigma**2 * np.einsum("ni,nj->nij", j, j)
    return cov


def camera_covariance(
    directions: FloatArray,
    height_m: FloatArray,
    *,
    mount_to_ned: FloatArray,
    fx: FloatArray,
    fy: FloatArray,
    noise: NoiseModel,
    dheight_dalt: float = 1.0,
) -> FloatArray:
    """Covariance (N, 2, 2) of the ray-cast fix's north/east (m²).

    ``directions`` are the NED rays (N, 3), ``height_m`` the camera's height above the target
    plane, ``mount_to_ned`` the `Orientation` matrices, ``dheight_dalt`` ∂height/∂alt_m.
    """
    d, h, r = directions, np.broadcast_to(height_m, directions.shape[:1]), mount_to_ned
    down = np.broadcast_to(np.array([0.0, 0.0, 1.0]), d.shape)
    rad = np.pi / 180.0
    columns = [
        (
            np.stack([d[:, 0] / d[:, 2], d[:, 1] / d[:, 2]], axis=-1) * dheight_dalt,
            noise.sigma_alt_m,
        ),
        (_ground_jacobian(d, np.cross(down, d), h), noise.sigma_heading_deg * rad),
        (_ground_jacobian(d, np.cross(r[:, :, 1], d), h), noise.sigma_attitude_deg * rad),
        (_ground_jacobian(d, np.cross(r[:, :, 0], d), h), noise.sigma_attitude_deg * rad),
        (_ground_jacobian(d, r[:, :, 1] / fx[:, None], h), noise.sigma_pixel_px),
        (_ground_jacobian(d, r[:, :, 2] / fy[:, None], h), noise.sigma_pixel_px),
    ]
    return _outer_sum(columns, len(d), noise.sigma_gps_m)


def paper_covariance(
    height_m: FloatArray,
    x_norm: FloatArray,
    y_norm: FloatArray,
    *,
    heading_deg: FloatArray,
    pitch_deg: FloatArray,
    fx: FloatArray,
    fy: FloatArray,
    noise: NoiseModel,
    dheight_dalt: float = 1.0,
) -> FloatArray:
    """Covariance (N, 2, 2) of the paper formula's north/east, by central differences."""
    inputs = (height_m, x_norm, y_norm, heading_deg, pitch_deg)
    base = [np.broadcast_to(a, x_norm.shape).astype(np.float64) for a in inputs]
    steps = [1e-3, 1e-6, 1e-6, 1e-4, 1e-4]
    sigmas = [
        noise.sigma_alt_m * dheight_dalt,
        noise.sigma_pixel_px / fx,
        noise.sigma_pixel_px / fy,
        noise.sigma_heading_deg,
        noise.sigma_attitude_deg,
    ]
    n = len(x_norm)
    cov = np.zeros((n, 2, 2))
    cov[:, 0, 0] = cov[:, 1, 1] = noise.sigma_gps_m**2
    for k, (step, sigma) in enumerate(zip(steps, sigmas, strict=True)):
        hi = list(base)
        lo = list(base)
        hi[k] = base[k] + step
        lo[k] = base[k] - step
        n_hi, e_hi = paper_offsets(*hi)
        n_lo, e_lo = paper_offsets(*lo)
        j = np.stack([(n_hi - n_lo) / (2 * step), (e_hi - e_lo) / (2 * step)], axis=-1)
        s = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n,))
        cov += (s**2)[:, None, None] * np.einsum("ni,nj->nij", j, j)
    return cov


def timing_covariance(
    north_m: FloatArray,
    east_m: FloatArray,
    *,
    velocity_ne: tuple[float, float],
    turn_rate_dps: float,
    sigma_t_s: float,
) -> FloatArray:
    """Covariance (N, 2, 2) of the error a frame-time error of 1-σ ``sigma_t_s`` makes.

    Taking the pose δt away from the exposure moves the camera by ``v·δt`` and turns its
    footprint about the camera by ``ω·δt``, which moves a fix ``(north, east)`` from the camera
    by ``ω·δt·(−east, north)``. Both come from the same δt, so the error is ``δt·u`` with
    ``u = v + ω·(−east, north)`` and the covariance ``σt²·u·uᵀ``: the speed × σt and yaw rate
    × σt × range of the fix, in quadrature with the other inputs once added to their covariance.
    """
    omega = np.deg2rad(turn_rate_dps)
    u = np.stack([velocity_ne[0] - omega * east_m, velocity_ne[1] + omega * north_m], axis=-1)
    cov: FloatArray = sigma_t_s**2 * np.einsum("ni,nj->nij", u, u)
    return cov


def major_sigma(cov: FloatArray) -> FloatArray:
    """1-σ along the major axis of 2×2 covariances (N, 2, 2): √(largest eigenvalue), m."""
    a, b, c = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    half = (a - c) / 2
    return np.sqrt((a + c) / 2 + np.sqrt(half * half + b * b))
