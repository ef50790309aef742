"""`Geolocator`: the `[geo]` and `[camera]` sections mapped onto the pure functions, for the daemon.

It holds what does not change per frame (intrinsics, noise model, calibration, terrain,
method, anchor) and turns telemetry + boxes into `Fixes` and a track's fixes into a `FusedFix`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sard.config.camera import CameraConfig
from sard.config.geo import GeoConfig
from sard.geo.datum import FlatTerrain, TerrainProvider, height_above_ground
from sard.geo.dem import Dem, open_dem
from sard.geo.fix import Fixes, ground_fix
from sard.geo.frames import (
    ArrayLike,
    FloatArray,
    GimbalFrame,
    GimbalQuaternionFrame,
    Orientation,
    fixed_mount_orientation,
    orientation_from_angles,
    orientation_from_quaternions,
)
from sard.geo.fusion import FusedFix, fuse_fixes
from sard.geo.intrinsics import Intrinsics
from sard.geo.observations import Calibration
from sard.geo.terrain import TerrainSource, flat_fixes, terrain_fix
from sard.geo.uncertainty import NoiseModel


def box_anchor(
    boxes_xyxy: ArrayLike, anchor: str, center_height_m: float = 0.9
) -> tuple[FloatArray, FloatArray, float]:
    """Anchor pixel ``(u, v)`` of boxes ``(N, 4)`` as x1, y1, x2, y2, and its height (m).

    ``bottom``: bottom-centre, on the ground (0 m). ``center``: the box centre, a standing
    person's ~``center_height_m`` above the ground — ignoring that shifts an oblique fix
    ~1 m away from the camera.
    """
    b = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    u = (b[:, 0] + b[:, 2]) / 2
    if anchor == "bottom":
        return u, b[:, 3].copy(), 0.0
    if anchor == "center":
        return u, (b[:, 1] + b[:, 3]) / 2, center_height_m
    raise ValueError(f"anchor must be 'bottom' or 'center', got {anchor!r}")


@dataclass(frozen=True, slots=True)
class Geolocator:
    """Per-config geolocation: build with `Geolocator.from_config`."""

    geo: GeoConfig
    camera: CameraConfig
    intrinsics: Intrinsics
    noise: NoiseModel
    calibration: Calibration
    terrain: TerrainProvider
    dem: Dem | None = None
    """``[geo] dem``: the ray-march's terrain (camera method only), None = flat."""

    @classmethod
    def from_config(
        cls,
        geo: GeoConfig,
        camera: CameraConfig,
        terrain: TerrainProvider | None = None,
        *,
        dem: Dem | None = None,
    ) -> Geolocator:
        """Intrinsics and calibration from ``camera``, method/noise/datum from ``geo``; the DEM
        files of ``[geo] dem`` are opened here (`ConfigError`) unless ``dem`` is given."""
        return cls(
            geo=geo,
            camera=camera,
            intrinsics=Intrinsics.from_config(camera),
            noise=NoiseModel.from_config(geo),
            calibration=Calibration(
                gimbal_pitch_bias_deg=camera.gimbal_pitch_bias_deg,
                heading_bias_deg=camera.heading_bias_deg,
                alt_scale=camera.alt_scale,
            ),
            terrain=terrain or FlatTerrain(geo.ground_elevation_m),
            dem=dem if dem is not None else open_dem(geo),
        )

    @property
    def flat_source(self) -> TerrainSource:
        """The terrain source of a flat fix under ``[geo] datum``."""
        return "flat-home" if self.geo.datum == "relative" else "flat-configured"

    def height_above_ground(
        self,
        lat_deg: ArrayLike,
        lon_deg: ArrayLike,
        *,
        relative_alt_m: ArrayLike | None = None,
        amsl_alt_m: ArrayLike | None = None,
    ) -> FloatArray:
        """``alt_m`` for the fix from the autopilot's altitudes, per ``[geo] datum``."""
        return height_above_ground(
            self.geo.datum,
            relative_alt_m=relative_alt_m,
            amsl_alt_m=amsl_alt_m,
            lat_deg=lat_deg,
            lon_deg=lon_deg,
            terrain=self.terrain,
        )

    def orientation_from_quaternions(
        self,
        gimbal_q: ArrayLike,
        vehicle_q: ArrayLike | None = None,
        *,
        gimbal_frame: GimbalQuaternionFrame = "north",
    ) -> Orientation:
        """See `orientation_from_quaternions`; the calibration's angle biases are applied."""
        return orientation_from_quaternions(
            gimbal_q,
            vehicle_q,
            gimbal_frame=gimbal_frame,
            heading_bias_deg=self.calibration.heading_bias_deg,
            gimbal_pitch_bias_deg=self.calibration.gimbal_pitch_bias_deg,
        )

    def orientation_fixed_mount(self, vehicle_q: ArrayLike) -> Orientation:
        """The camera of ``[camera] mount = "fixed"`` on a vehicle at attitude ``vehicle_q``
        (body → NED), with the calibration's angle biases (`fixed_mount_orientation`)."""
        cam = self.camera
        return fixed_mount_orientation(
            vehicle_q,
            mount_pitch_deg=cam.mount_pitch_deg,
            mount_roll_deg=cam.mount_roll_deg,
            mount_yaw_deg=cam.mount_yaw_deg,
            heading_bias_deg=self.calibration.heading_bias_deg,
            gimbal_pitch_bias_deg=self.calibration.gimbal_pitch_bias_deg,
        )

    def orientation_from_angles(
        self,
        yaw_deg: ArrayLike,
        pitch_deg: ArrayLike = 0.0,
        roll_deg: ArrayLike = 0.0,
        *,
        gimbal_pitch_deg: ArrayLike = -90.0,
        gimbal_yaw_deg: ArrayLike = 0.0,
        gimbal_roll_deg: ArrayLike = 0.0,
        gimbal_frame: GimbalFrame | None = None,
    ) -> Orientation:
        """See `orientation_from_angles`, with the biases; the gimbal angles' frame is
        ``[camera] gimbal_frame`` unless the source says (a DJI log's angles are earth-framed)."""
        return orientation_from_angles(
            yaw_deg,
            pitch_deg,
            roll_deg,
            gimbal_pitch_deg=gimbal_pitch_deg,
            gimbal_yaw_deg=gimbal_yaw_deg,
            gimbal_roll_deg=gimbal_roll_deg,
            gimbal_frame=gimbal_frame or self.camera.gimbal_frame,
            heading_bias_deg=self.calibration.heading_bias_deg,
            gimbal_pitch_bias_deg=self.calibration.gimbal_pitch_bias_deg,
        )

    def fix_pixels(
        self,
        lat_deg: ArrayLike,
        lon_deg: ArrayLike,
        alt_m: ArrayLike,
        u: ArrayLike,
        v: ArrayLike,
        *,
        orientation: Orientation,
        target_height_m: ArrayLike = 0.0,
        alt_amsl_m: ArrayLike = float("nan"),
    ) -> Fixes:
        """`ground_fix` with this config's method, range, noise and altitude scale; with a
        DEM (camera method) and the camera's AMSL altitude, `terrain_fix` over it, ``alt_m``
        being the flat fallback. Every fix is marked with its terrain source."""
        flat_ground = self.geo.ground_elevation_m if self.geo.datum == "amsl" else float("nan")
        if self.dem is not None and self.geo.method == "camera":
            return terrain_fix(
                lat_deg, lon_deg, alt_amsl_m, u, v, orientation=orientation,
                intrinsics=self.intrinsics, terrain=self.dem,
                resolution_m=self.dem.resolution_m, dem_sigma_m=self.geo.dem_sigma_m,
                flat_alt_m=alt_m, flat_source=self.flat_source, flat_ground_alt_m=flat_ground,
                target_height_m=target_height_m, alt_scale=self.calibration.alt_scale,
                max_range_m=self.geo.max_range_m, noise=self.noise,
            )  # fmt: skip
        fixes = ground_fix(
            lat_deg,
            lon_deg,
            alt_m,
            u,
            v,
            orientation=orientation,
            intrinsics=self.intrinsics,
            method=self.geo.method,
            target_height_m=target_height_m,
            alt_scale=self.calibration.alt_scale,
            max_range_m=self.geo.max_range_m,
            noise=self.noise,
        )
        return flat_fixes(fixes, self.flat_source, flat_ground)

    def fix_boxes(
        self,
        lat_deg: ArrayLike,
        lon_deg: ArrayLike,
        alt_m: ArrayLike,
        boxes_xyxy: ArrayLike,
        orientation: Orientation,
        *,
        alt_amsl_m: ArrayLike = float("nan"),
    ) -> Fixes:
        """Fixes of detection boxes ``(N, 4)`` (pixels, x1 y1 x2 y2) at ``[geo] anchor``;
        ``alt_amsl_m`` is the camera's AMSL altitude for the DEM (NaN: flat)."""
        u, v, height = box_anchor(boxes_xyxy, self.geo.anchor, self.geo.center_height_m)
        return self.fix_pixels(
            lat_deg, lon_deg, alt_m, u, v, orientation=orientation, target_height_m=height,
            alt_amsl_m=alt_amsl_m,
        )  # fmt: skip

    def fuse(self, fixes: Fixes) -> FusedFix:
        """One track's fixes → one position (failed fixes count as rejected)."""
        return fuse_fixes(
            fixes.est_lat,
            fixes.est_lon,
            fixes.cov,
            gate_chi2=self.geo.fusion_gate_chi2,
            common_sigma_m=self.geo.fusion_common_sigma_m,
        )
