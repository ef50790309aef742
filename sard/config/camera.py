"""`[camera]`: where frames come from, and the camera's geometry and calibration."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from sard.config.base import Section

Mount = Literal["gimbal", "fixed"]
"""`CameraConfig.mount`: on a gimbal, or hard-mounted on the airframe."""

MAX_DISTORTION = 100.0
"""Largest |coefficient| accepted in `CameraConfig.distortion`."""


class CameraConfig(Section):
    """One camera: a V4L2 device, an RTSP stream, a video file or an image folder."""

    kind: Literal["rgb", "thermal"] = Field(
        "rgb", description="Modality; picks the default detector model for it."
    )
    source: str = Field(
        "/dev/video0",
        min_length=1,
        max_length=4096,
        description="`/dev/videoN`, `rtsp://…`, a video file, an image folder, or `mavlink`: the "
        "RTSP stream the MAVLink camera announces (VIDEO_STREAM_INFORMATION; docs/camera.md).",
    )
    width: int = Field(1920, gt=0, le=16384, description="Frame width in pixels.")
    height: int = Field(1080, gt=0, le=16384, description="Frame height in pixels.")
    fps: float = Field(30.0, gt=0, le=1000, description="Nominal frame rate (frames/s).")
    fourcc: str = Field(
        "MJPG", min_length=4, max_length=4, description="V4L2 pixel format (four characters)."
    )
    realtime: bool = Field(
        True,
        description="Video files and folders: pace frames in real time (a file at its own frame "
        "rate, else `fps`; a folder at `fps`); false = as fast as they decode.",
    )
    loop: bool = Field(False, description="Video files and folders: start over at the end.")
    retry_interval_s: float = Field(
        2.0, gt=0, le=300, description="Seconds between reconnect attempts of a lost source."
    )
    retry_max_s: float = Field(
        30.0,
        gt=0,
        le=3600,
        description="Longest wait between reconnects once a source has restarted more than 5 "
        "times in 60 s (the wait doubles per restart beyond 5, up to this).",
    )
    open_timeout_s: float = Field(
        5.0, gt=0, le=120, description="RTSP: give up opening a stream after this many seconds."
    )
    rtsp_transport: Literal["tcp", "udp"] = Field(
        "tcp", description="RTSP: RTP over the RTSP TCP connection (`tcp`, robust) or `udp`."
    )
    hfov_deg: float = Field(76.0, gt=0, lt=180, description="Horizontal field of view (degrees).")
    vfov_deg: float = Field(49.0, gt=0, lt=180, description="Vertical field of view (degrees).")
    fx: float | None = Field(
        None, gt=0, le=1e6, description="Focal length x in pixels (overrides FOV)."
    )
    fy: float | None = Field(
        None, gt=0, le=1e6, description="Focal length y in pixels (overrides FOV)."
    )
    ppx: float | None = Field(
        None, ge=0, le=16384, description="Principal point x (default: centre)."
    )
    ppy: float | None = Field(
        None, ge=0, le=16384, description="Principal point y (default: centre)."
    )
    distortion: list[float] = Field(
        default_factory=list,
        max_length=14,
        description="OpenCV distortion coefficients k1, k2, p1, p2[, k3…]; empty = none.",
    )
    follow_zoom: bool = Field(
        True,
        description="With a MAVLink camera (CAMERA_FOV_STATUS): each frame's focal lengths "
        "follow the field of view it announced at the frame's time, relative to its widest "
        "(the configured geometry is the camera at its widest); false = the configured "
        "geometry always.",
    )
    centre_check_m: float = Field(
        0.0,
        ge=0,
        le=1000,
        description="With a MAVLink camera that says where its image centre is on the ground "
        "(CAMERA_FOV_STATUS): `/healthz` check `centre` is degraded when sard's own centre (the "
        "mount, gimbal and heading every fix uses) is farther from it than this plus a tenth of "
        "the range (m; 0 = no check: a camera's own estimate may be crude).",
    )
    fov_tolerance_deg: float = Field(
        3.0,
        gt=0,
        le=45,
        description="A MAVLink camera's announced widest hfov differing from the configured "
        "one by more than this is a start-up warning and degrades health.",
    )
    mount: Mount = Field(
        "gimbal",
        description="`gimbal`: the camera's attitude is the gimbal's "
        "(GIMBAL_DEVICE_ATTITUDE_STATUS); `fixed`: hard-mounted, its attitude is the "
        "vehicle's turned by `mount_pitch_deg`, `mount_roll_deg`, `mount_yaw_deg` (no gimbal "
        "stream is asked for, read or required).",
    )
    mount_pitch_deg: float = Field(
        -90.0,
        ge=-90,
        le=0,
        description="Fixed mount: boresight pitch relative to the airframe; 0 = along the "
        "nose, −90 = straight down on a level vehicle.",
    )
    mount_roll_deg: float = Field(
        0.0,
        ge=-90,
        le=90,
        description="Fixed mount: roll about the boresight (image right side down +).",
    )
    mount_yaw_deg: float = Field(
        0.0,
        ge=-180,
        le=180,
        description="Fixed mount: boresight yaw relative to the nose (clockwise +, 90 = right).",
    )
    gimbal_frame: Literal["earth", "body"] = Field(
        "earth",
        description="Gimbal pitch/roll relative to the horizon (`earth`) or the airframe (`body`).",
    )
    gimbal_pitch_bias_deg: float = Field(
        0.0,
        ge=-30,
        le=30,
        description="Added to the reported gimbal pitch (`sard calibrate`).",
    )
    heading_bias_deg: float = Field(
        0.0, ge=-30, le=30, description="Added to the reported heading (from `sard calibrate`)."
    )
    alt_scale: float = Field(
        1.0,
        gt=0.5,
        le=2.0,
        description="Multiplies the height above ground (`sard calibrate`).",
    )
    latency_s: float = Field(
        0.0,
        ge=0,
        le=2.0,
        description="Seconds from exposure to a frame's arrival (sensor readout, encoder, "
        "network, decoder): subtracted from the arrival stamp before the pose is looked up. "
        "Typical: 0.03–0.1 (USB/V4L2), 0.15–0.4 (RTSP H.264); see docs/geolocation.md.",
    )
    latency_sigma_s: float = Field(
        0.05,
        ge=0,
        le=1.0,
        description="1-σ of `latency_s` (s): each fix's uncertainty gains speed × σ and "
        "yaw rate × σ × range, in quadrature.",
    )

    @model_validator(mode="after")
    def _focal_pairs(self) -> CameraConfig:
        if (self.fx is None) != (self.fy is None):
            raise ValueError("fx and fy must be given together")
        if self.retry_max_s < self.retry_interval_s:
            raise ValueError("retry_max_s must be at least retry_interval_s")
        if self.ppx is not None and self.ppx > self.width:
            raise ValueError(f"ppx {self.ppx:g} lies outside the {self.width}-pixel-wide image")
        if self.ppy is not None and self.ppy > self.height:
            raise ValueError(f"ppy {self.ppy:g} lies outside the {self.height}-pixel-high image")
        return self

    @field_validator("distortion")
    @classmethod
    def _plausible_distortion(cls, coeffs: list[float]) -> list[float]:
        # real lenses stay within a few units; 1e308 overflows the undistortion to inf
        if any(abs(c) > MAX_DISTORTION for c in coeffs):
            raise ValueError(f"distortion coefficients must be within ±{MAX_DISTORTION:g}")
        return coeffs

    @field_validator("fourcc")
    @classmethod
    def _ascii_fourcc(cls, code: str) -> str:
        if not all(" " <= ch <= "~" for ch in code):
            raise ValueError("fourcc must be four printable ASCII characters (e.g. MJPG, YUYV)")
        return code
