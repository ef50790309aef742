"""Telemetry pose → camera pose: the datum, the gimbal frame and the calibration biases."""

from __future__ import annotations

from sard.config import SardConfig
from sard.geo.frames import orientation_from_angles, orientation_from_quaternions
from sard.service.pipeline import CameraPose
from sard.telemetry.buffer import Pose


def camera_pose(pose: Pose, cfg: SardConfig) -> CameraPose:
    """The camera's pose for geolocation from the vehicle's pose at a frame's capture time.

    Height above ground: ``datum = relative`` uses the height above home (flat ground at home
    level); ``datum = amsl`` uses AMSL altitude minus ``geo.ground_elevation_m``. The gimbal
    quaternion from the telemetry is earth-framed (yaw from north); without a gimbal stream
    the camera is taken as hard-mounted looking straight down (``gimbal_frame = body``).
    """
    cam = cfg.camera
    if cfg.geo.datum == "amsl":
        alt = pose.alt_amsl_m - cfg.geo.ground_elevation_m
    else:
        alt = pose.alt_rel_m
    if pose.gimbal_q is not None:
        orientation = orientation_from_quaternions(
            pose.gimbal_q,
            pose.q,
            gimbal_frame="north",
            heading_bias_deg=cam.heading_bias_deg,
            gimbal_pitch_bias_deg=cam.gimbal_pitch_bias_deg,
        )
    else:
        orientation = orientation_from_angles(
            pose.yaw_deg,
            pose.pitch_deg,
            pose.roll_deg,
            gimbal_pitch_deg=-90.0,
            gimbal_frame="body",
            heading_bias_deg=cam.heading_bias_deg,
            gimbal_pitch_bias_deg=cam.gimbal_pitch_bias_deg,
        )
    return CameraPose(
        t=pose.t,
        lat_deg=pose.lat_deg,
        lon_deg=pose.lon_deg,
        alt_m=alt,
        orientation=orientation,
        heading_deg=pose.yaw_deg,
        alt_amsl_m=pose.alt_amsl_m,
    )
