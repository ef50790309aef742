"""Telemetry pose → camera pose: the datum, the gimbal frame and the calibration biases."""

from __future__ import annotations

from sard.geo.engine import Geolocator
from sard.service.pipeline import CameraPose
from sard.telemetry.buffer import Pose


def camera_pose(pose: Pose, geolocator: Geolocator) -> CameraPose:
    """The camera's pose for geolocation from the vehicle's pose at a frame's capture time.

    The height above ground follows ``[geo] datum`` (relative: above home; amsl: minus the
    terrain). ``[camera] mount = "fixed"``: the vehicle's attitude turned by the mount angles
    (`fixed_mount_orientation`). On a gimbal, the telemetry's gimbal quaternion is earth-framed
    with yaw from north (a vehicle-frame gimbal already composed with the heading at
    ``pose.t``); without a gimbal stream (only with
    ``telemetry.require_gimbal = false``) the camera is taken as mounted per
    ``[camera] gimbal_frame`` looking straight down. Calibration biases are applied.
    """
    alt = float(
        geolocator.height_above_ground(
            pose.lat_deg, pose.lon_deg, relative_alt_m=pose.alt_rel_m, amsl_alt_m=pose.alt_amsl_m
        )[0]
    )
    if geolocator.camera.mount == "fixed":
        orientation = geolocator.orientation_fixed_mount(pose.q)
    elif pose.gimbal_q is not None:
        orientation = geolocator.orientation_from_quaternions(
            pose.gimbal_q, pose.q, gimbal_frame="north"
        )
    else:
        orientation = geolocator.orientation_from_angles(
            pose.yaw_deg, pose.pitch_deg, pose.roll_deg, gimbal_pitch_deg=-90.0
        )
    return CameraPose(
        t=pose.t,
        lat_deg=pose.lat_deg,
        lon_deg=pose.lon_deg,
        alt_m=alt,
        orientation=orientation,
        heading_deg=pose.yaw_deg,
        alt_amsl_m=pose.alt_amsl_m,
        velocity_ne=pose.velocity_ne,
        turn_rate_dps=pose.turn_rate_dps,
        calibration=geolocator.calibration,
    )
