"""Geolocation: pixel + pose → GPS fix, with uncertainty and multi-frame fusion (numpy, no I/O).

Conventions (docs/geolocation.md): NED world frame at the camera; yaw 0 = north, clockwise;
MAVLink gimbal v2 angles (pitch −90 = nadir); OpenCV pixels and optical frame; quaternions
``(w, x, y, z)``. Everything is vectorised over N fixes.

The daemon's path: `Geolocator.from_config(geo, camera)` → ``orientation_from_quaternions`` →
``fix_boxes`` (→ `Fixes`: est_lat/est_lon, north/east, sigma_m, cov, status, reason) → per
track ``fuse`` (→ `FusedFix`). The same steps as free functions: `Intrinsics`,
`orientation_from_angles` / `orientation_from_quaternions`, `ground_fix`, `fuse_fixes`;
`project` is the inverse of the ray cast; `fit_calibration` fits `Calibration`. Over terrain:
`Dem` (GeoTIFF/.hgt, the one module with file I/O), `march`, `terrain_fix`.
"""

from sard.geo.calibrate import (
    PARAMETERS,
    CalibrationResult,
    HoldoutResult,
    cross_validate,
    fit_calibration,
    target_errors,
    target_residuals,
)
from sard.geo.camera import intersect_ground, project, ray_directions
from sard.geo.datum import FlatTerrain, TerrainProvider, height_above_ground
from sard.geo.dem import Dem, open_dem
from sard.geo.engine import Geolocator, box_anchor
from sard.geo.fix import (
    STATUS_INVALID,
    STATUS_NO_INTERSECTION,
    STATUS_OK,
    Fixes,
    Method,
    ground_fix,
)
from sard.geo.frames import (
    OPTICAL_TO_MOUNT,
    Orientation,
    euler_matrix,
    fixed_mount_orientation,
    matrix_quaternion,
    orientation_from_angles,
    orientation_from_quaternions,
    quaternion_matrix,
    quaternion_yaw_deg,
)
from sard.geo.fusion import FusedFix, fuse_fixes
from sard.geo.intrinsics import Intrinsics
from sard.geo.observations import INPUT_COLUMNS, Calibration, Observations
from sard.geo.paper import EARTH_CIRCUMFERENCE_M, paper_latlon, paper_offsets
from sard.geo.raymarch import RayHits, march
from sard.geo.terrain import TerrainSource, terrain_fix
from sard.geo.uncertainty import NoiseModel, major_sigma

__all__ = [
    "EARTH_CIRCUMFERENCE_M",
    "INPUT_COLUMNS",
    "OPTICAL_TO_MOUNT",
    "PARAMETERS",
    "STATUS_INVALID",
    "STATUS_NO_INTERSECTION",
    "STATUS_OK",
    "Calibration",
    "CalibrationResult",
    "Dem",
    "Fixes",
    "FlatTerrain",
    "FusedFix",
    "Geolocator",
    "HoldoutResult",
    "Intrinsics",
    "Method",
    "NoiseModel",
    "Observations",
    "Orientation",
    "RayHits",
    "TerrainProvider",
    "TerrainSource",
    "box_anchor",
    "cross_validate",
    "euler_matrix",
    "fit_calibration",
    "fixed_mount_orientation",
    "fuse_fixes",
    "ground_fix",
    "height_above_ground",
    "intersect_ground",
    "major_sigma",
    "march",
    "matrix_quaternion",
    "open_dem",
    "orientation_from_angles",
    "orientation_from_quaternions",
    "paper_latlon",
    "paper_offsets",
    "project",
    "quaternion_matrix",
    "quaternion_yaw_deg",
    "ray_directions",
    "target_errors",
    "target_residuals",
    "terrain_fix",
]
