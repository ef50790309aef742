"""Rotations between the camera, the gimbal, the airframe and the local NED frame.

Conventions (see docs/geolocation.md):

* World frame: NED (north, east, down) at the camera.
* Vehicle attitude: yaw ψ (0 = north, clockwise +), pitch θ (nose up +), roll φ (right wing
  down +); ``R_body = Rz(ψ)·Ry(θ)·Rx(φ)`` maps body (forward, right, down) vectors to NED.
* Gimbal angles follow MAVLink gimbal protocol v2: pitch 0 = horizontal, −90 = straight down;
  pitch and roll relative to the horizon, yaw relative to the vehicle heading.
* The *mount frame* of the camera is (forward = boresight, right = image right, down = image
  down). An `Orientation` holds ``R_cam``: mount frame → NED, one 3×3 matrix per fix.
* The *optical frame* is OpenCV's (x = image right, y = image down, z = boresight), so
  ``(forward, right, down) = (z, x, y)``: `OPTICAL_TO_MOUNT`.

Every function is vectorised: angles are arrays (or scalars) in degrees that broadcast to a
common shape ``(N,)``; matrices are ``(N, 3, 3)``; quaternions are ``(N, 4)`` in ``w, x, y, z``
order (Hamilton, active rotation of the child frame's vectors into the parent frame).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
ArrayLike = npt.ArrayLike

GimbalFrame = Literal["earth", "body"]
GimbalQuaternionFrame = Literal["north", "forward", "body"]

OPTICAL_TO_MOUNT: FloatArray = np.array(
    [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=np.float64
)
"""Optical (x right, y down, z boresight) → mount (forward, right, down)."""


def _angles(*values: ArrayLike) -> list[FloatArray]:
    arrays = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in values))
    return [np.radians(a) for a in arrays]


def _stack(rows: list[list[FloatArray]]) -> FloatArray:
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def rot_x(angle_deg: ArrayLike) -> FloatArray:
    """Rotation about the x (forward/north) axis by ``angle_deg`` (right-hand rule): (N, 3, 3)."""
    (a,) = _angles(angle_deg)
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return _stack([[o, z, z], [z, c, -s], [z, s, c]])


def rot_y(angle_deg: ArrayLike) -> FloatArray:
    """Rotation about the y (right/east) axis: positive pitches the x axis up (−z): (N, 3, 3)."""
    (a,) = _angles(angle_deg)
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return _stack([[c, z, s], [z, o, z], [-s, z, c]])


def rot_z(angle_deg: ArrayLike) -> FloatArray:
    """Rotation about the z (down) axis: positive turns north towards east: (N, 3, 3)."""
    (a,) = _angles(angle_deg)
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return _stack([[c, -s, z], [s, c, z], [z, z, o]])


def euler_matrix(yaw_deg: ArrayLike, pitch_deg: ArrayLike, roll_deg: ArrayLike) -> FloatArray:
    """``Rz(yaw)·Ry(pitch)·Rx(roll)`` (aerospace ZYX order), child → parent: (N, 3, 3)."""
    return rot_z(yaw_deg) @ rot_y(pitch_deg) @ rot_x(roll_deg)


def quaternion_matrix(q: ArrayLike) -> FloatArray:
    """Rotation matrices of quaternions ``(w, x, y, z)`` (normalised here): (N, 3, 3).

    A quaternion of zero or non-finite norm gives a matrix of NaNs (the fix is then invalid).
    """
    qa = np.atleast_2d(np.asarray(q, dtype=np.float64))
    if qa.shape[-1] != 4:
        raise ValueError(f"quaternions must have 4 components (w, x, y, z), got {qa.shape}")
    norm = np.linalg.norm(qa, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        qa = np.where(norm > 1e-12, qa / norm, np.nan)
    w, x, y, z = qa[..., 0], qa[..., 1], qa[..., 2], qa[..., 3]
    return _stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_quaternion(r: ArrayLike) -> FloatArray:
    """Quaternions ``(w, x, y, z)`` with w ≥ 0 of rotation matrices (N, 3, 3): (N, 4)."""
    m = np.asarray(r, dtype=np.float64).reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    # Shepperd's method: pick the largest of 4w², 4x², 4y², 4z² for numerical stability.
    cands = np.stack(
        [1 + tr, 1 + 2 * m[:, 0, 0] - tr, 1 + 2 * m[:, 1, 1] - tr, 1 + 2 * m[:, 2, 2] - tr], axis=1
    )
    k = np.argmax(cands, axis=1)
    s = np.sqrt(np.maximum(cands[np.arange(len(m)), k], 1e-300))
    q = np.empty((len(m), 4))
    d21, d02, d10 = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
    s01, s02, s12 = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    table = [
        (s, d21 / s, d02 / s, d10 / s),
        (d21 / s, s, s01 / s, s02 / s),
        (d02 / s, s01 / s, s, s12 / s),
        (d10 / s, s02 / s, s12 / s, s),
    ]
    for i, comps in enumerate(table):
        sel = k == i
        q[sel] = np.stack([c[sel] for c in comps], axis=1) / 2
    return np.where(q[:, :1] < 0, -q, q)


def quaternion_yaw_deg(q: ArrayLike) -> FloatArray:
    """Yaw (0 = north, clockwise +) of a body → NED quaternion ``(w, x, y, z)``, degrees."""
    r = quaternion_matrix(q)
    return np.degrees(np.arctan2(r[:, 1, 0], r[:, 0, 0]))


@dataclass(frozen=True, slots=True)
class Orientation:
    """Camera orientation of N fixes: ``matrix[i]`` maps mount (fwd, right, down) → NED."""

    matrix: FloatArray

    def __len__(self) -> int:
        return int(self.matrix.shape[0])

    @property
    def optical_to_ned(self) -> FloatArray:
        """Optical (x right, y down, z boresight) → NED: (N, 3, 3)."""
        return self.matrix @ OPTICAL_TO_MOUNT

    @property
    def heading_deg(self) -> FloatArray:
        """Direction of image-up on the ground (0 = north, clockwise), degrees in (−180, 180].

        The sum of the horizontal boresight and the horizontal image-up axis: both point the
        same way for a camera looking between the horizon and the nadir, and one of them is
        always long enough to define the heading (image-up at nadir, boresight when level).
        """
        m = self.matrix
        vx = m[:, 0, 0] - m[:, 0, 2]
        vy = m[:, 1, 0] - m[:, 1, 2]
        return np.degrees(np.arctan2(vy, vx))

    @property
    def pitch_deg(self) -> FloatArray:
        """Boresight elevation in the vertical plane of `heading_deg`, degrees: MAVLink's gimbal
        pitch (0 = horizontal, −90 = nadir; below −90 the camera looks back past the nadir,
        which keeps the pitch continuous through the nadir)."""
        m = self.matrix
        heading = np.radians(self.heading_deg)
        along = m[:, 0, 0] * np.cos(heading) + m[:, 1, 0] * np.sin(heading)
        out: FloatArray = np.degrees(np.arctan2(-m[:, 2, 0], along))
        return out

    def with_bias(self, *, heading_deg: ArrayLike = 0.0, pitch_deg: ArrayLike = 0.0) -> Orientation:
        """The orientation turned by a heading bias (about down) and a pitch bias (about the
        camera's right axis): what `sard calibrate`'s two angles mean for any orientation."""
        return Orientation(rot_z(heading_deg) @ self.matrix @ rot_y(pitch_deg))


def orientation_from_angles(
    yaw_deg: ArrayLike,
    pitch_deg: ArrayLike = 0.0,
    roll_deg: ArrayLike = 0.0,
    *,
    gimbal_pitch_deg: ArrayLike = -90.0,
    gimbal_yaw_deg: ArrayLike = 0.0,
    gimbal_roll_deg: ArrayLike = 0.0,
    gimbal_frame: GimbalFrame = "earth",
    heading_bias_deg: ArrayLike = 0.0,
    gimbal_pitch_bias_deg: ArrayLike = 0.0,
) -> Orientation:
    """Camera orientation from vehicle and gimbal Euler angles (degrees).

    ``gimbal_frame = "earth"`` (a stabilised gimbal, MAVLink v2 angles):
    ``R_cam = Rz(ψ + g_yaw)·Ry(g_pitch)·Rx(g_roll)``: vehicle pitch and roll do not tilt it.
    ``gimbal_frame = "body"`` (hard mount or body-relative angles):
    ``R_cam = R_body·Rz(g_yaw)·Ry(g_pitch)·Rx(g_roll)``. The calibration biases are added
    to the heading ψ and to the gimbal pitch before the rotation is built.
    """
    yaw = np.asarray(yaw_deg, dtype=np.float64) + np.asarray(heading_bias_deg, dtype=np.float64)
    g_pitch = np.asarray(gimbal_pitch_deg, dtype=np.float64) + np.asarray(
        gimbal_pitch_bias_deg, dtype=np.float64
    )
    if gimbal_frame == "earth":
        yaw_total = yaw + np.asarray(gimbal_yaw_deg, dtype=np.float64)
        matrix = euler_matrix(yaw_total, g_pitch, gimbal_roll_deg)
        # Broadcast to the length of every input (vehicle pitch/roll do not enter the matrix).
        size = np.broadcast(
            np.empty(len(matrix)), np.atleast_1d(pitch_deg), np.atleast_1d(roll_deg)
        ).size
        matrix = np.broadcast_to(matrix, (size, 3, 3)).copy()
    elif gimbal_frame == "body":
        matrix = euler_matrix(yaw, pitch_deg, roll_deg) @ euler_matrix(
            gimbal_yaw_deg, g_pitch, gimbal_roll_deg
        )
    else:
        raise ValueError(f"gimbal_frame must be 'earth' or 'body', got {gimbal_frame!r}")
    return Orientation(matrix)


def orientation_from_quaternions(
    gimbal_q: ArrayLike,
    vehicle_q: ArrayLike | None = None,
    *,
    gimbal_frame: GimbalQuaternionFrame = "north",
    heading_bias_deg: ArrayLike = 0.0,
    gimbal_pitch_bias_deg: ArrayLike = 0.0,
) -> Orientation:
    """Camera orientation from quaternions ``(w, x, y, z)``.

    ``vehicle_q`` is the vehicle attitude, body → NED (MAVLink ATTITUDE_QUATERNION, MAVSDK
    ``telemetry.attitude_quaternion``). ``gimbal_q`` maps the gimbal mount frame (forward,
    right, down) to a reference frame chosen by ``gimbal_frame``:

    * ``"north"`` — earth frame, yaw relative to north (GIMBAL_DEVICE_ATTITUDE_STATUS with
      GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME; MAVSDK ``quaternion_north``): ``R_cam = R(g)``;
      ``vehicle_q`` is not needed.
    * ``"forward"`` — pitch/roll relative to the horizon, yaw relative to the vehicle heading
      (flag GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME; MAVSDK ``quaternion_forward``):
      ``R_cam = Rz(ψ_vehicle)·R(g)``, ψ the yaw of ``vehicle_q``.
    * ``"body"`` — relative to the airframe (a hard mount or a body-frame gimbal):
      ``R_cam = R(vehicle_q)·R(g)``.

    The heading bias turns the result about down, the pitch bias about the camera's right axis.
    """
    g = quaternion_matrix(gimbal_q)
    if gimbal_frame == "north":
        matrix = g
    else:
        if vehicle_q is None:
            raise ValueError(f"gimbal_frame={gimbal_frame!r} needs the vehicle quaternion")
        if gimbal_frame == "forward":
            matrix = rot_z(quaternion_yaw_deg(vehicle_q)) @ g
        elif gimbal_frame == "body":
            matrix = quaternion_matrix(vehicle_q) @ g
        else:
            raise ValueError(f"gimbal_frame must be north, forward or body, got {gimbal_frame!r}")
    return Orientation(matrix).with_bias(
        heading_deg=heading_bias_deg, pitch_deg=gimbal_pitch_bias_deg
    )


def fixed_mount_orientation(
    vehicle_q: ArrayLike,
    *,
    mount_pitch_deg: ArrayLike = -90.0,
    mount_roll_deg: ArrayLike = 0.0,
    mount_yaw_deg: ArrayLike = 0.0,
    heading_bias_deg: ArrayLike = 0.0,
    gimbal_pitch_bias_deg: ArrayLike = 0.0,
) -> Orientation:
    """Camera orientation of a hard-mounted camera: ``R_cam = R(vehicle_q)·Rz(m_yaw)·Ry(m_pitch)
    ·Rx(m_roll)``, the mount angles relative to the airframe (body FRD).

    The camera turns and tilts with the vehicle: on a level vehicle a mount pitch of −90 looks
    straight down, and a pitch p looks like a gimbal held at p along the vehicle's heading; a
    vehicle nosing down 10° for speed tilts the camera 10° further. The biases act as in
    `Orientation.with_bias` (heading about down, pitch about the camera's right axis).
    """
    mount = euler_matrix(mount_yaw_deg, mount_pitch_deg, mount_roll_deg)
    return Orientation(quaternion_matrix(vehicle_q) @ mount).with_bias(
        heading_deg=heading_bias_deg, pitch_deg=gimbal_pitch_bias_deg
    )
