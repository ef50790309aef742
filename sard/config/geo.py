"""`[geo]`: how a pixel becomes a GPS fix, and the noise model behind each fix's `sigma_m`."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from sard.config.base import Section


class GeoConfig(Section):
    """Geolocation method, ground datum and 1-σ input noise for the uncertainty model."""

    method: Literal["camera", "paper"] = Field(
        "camera", description="`camera` (full pinhole ray cast) or `paper` (the seed formula)."
    )
    anchor: Literal["bottom", "center"] = Field(
        "bottom", description="Ground contact point of a box: bottom-centre (feet) or centre."
    )
    datum: Literal["relative", "amsl"] = Field(
        "relative",
        description="Height above ground from relative (home) altitude, or AMSL minus "
        "`ground_elevation_m`.",
    )
    ground_elevation_m: float = Field(
        0.0, ge=-500, le=9000, description="Ground elevation AMSL (m) for `datum = amsl`."
    )
    dem: list[str] = Field(
        default_factory=list,
        max_length=16,
        description="DEM files for the ray-march over terrain: GeoTIFFs (any CRS) and SRTM/"
        "Copernicus `.hgt` tiles, or directories of them; the first that covers a point gives "
        "its height. Empty: flat ground per `datum`. Where no DEM covers a ray, the fix falls "
        "back to the flat datum (see docs/geolocation.md, Terrain).",
    )
    dem_sigma_m: float = Field(
        5.0,
        ge=0,
        le=100,
        description="1-σ vertical error of the DEM (m; ~5 m for SRTM and Copernicus GLO-30); "
        "enters `sigma_m` through the ray's grazing angle.",
    )
    dem_vertical_datum: Literal["geoid", "ellipsoid"] = Field(
        "geoid",
        description="Heights of the `dem` files: `geoid` (EGM96/EGM2008 heights, as SRTM and "
        "Copernicus, the datum of the autopilot's AMSL altitude) or `ellipsoid` (WGS84 "
        "heights: refused by the daemon, which has no geoid model to convert with).",
    )
    terrain_check_m: float = Field(
        15.0,
        ge=0,
        le=1000,
        description="ArduPilot's TERRAIN_REPORT against the `dem`: `/healthz` check `terrain` is "
        "degraded when its terrain height or its height above terrain differs from the DEM's by "
        "more than this (m; 0 = no check).",
    )
    center_height_m: float = Field(
        0.9,
        ge=0,
        le=5,
        description="Height above ground of a box centre (`anchor = center`): a standing "
        "person's is ~0.9 m (m).",
    )
    max_range_m: float = Field(
        2000.0, gt=0, le=50000, description="No fix beyond this horizontal range (m)."
    )
    sigma_gps_m: float = Field(1.5, ge=0, le=100, description="1-σ GPS horizontal error (m).")
    sigma_alt_m: float = Field(0.5, ge=0, le=100, description="1-σ height error (m).")
    sigma_heading_deg: float = Field(2.0, ge=0, le=45, description="1-σ heading error (deg).")
    sigma_attitude_deg: float = Field(
        1.0, ge=0, le=45, description="1-σ pitch/roll and gimbal angle error (deg)."
    )
    sigma_pixel_px: float = Field(3.0, ge=0, le=500, description="1-σ box anchor error (px).")
    fusion_gate_chi2: float = Field(
        9.21,
        gt=0,
        le=1000,
        description="Fusion: reject fixes whose squared Mahalanobis distance exceeds this "
        "(χ², 2 dof; 9.21 = 99 %).",
    )
    fusion_common_sigma_m: float = Field(
        0.0,
        ge=0,
        le=100,
        description="Fusion: 1-σ error shared by all fixes of a track (m), e.g. a GPS bias; "
        "added to the fused covariance, it does not average out.",
    )
    self_calibration: Literal["off", "report", "apply"] = Field(
        "off",
        description="In flight, fit the gimbal-pitch and heading biases to confirmed tracks "
        "that look stationary (docs/geolocation.md, Self-calibration): `off`; `report` (log, "
        "`/healthz`, `/metrics`); `apply` (also used for the fixes from then on, once every "
        "standard error is under `self_calibration_max_se_deg`).",
    )
    self_calibration_max_se_deg: float = Field(
        1.0,
        gt=0,
        le=10,
        description="Self-calibration: a fit is applied only when every bias's standard error "
        "is below this (deg).",
    )
    self_calibration_min_heading_span_deg: float = Field(
        90.0,
        ge=10,
        le=360,
        description="Self-calibration: least camera-heading change across a track's fixes for "
        "it to feed the fit (deg).",
    )
    self_calibration_min_fixes: int = Field(
        8, ge=3, le=10000, description="Self-calibration: fewest fixes of a fed track."
    )
    self_calibration_interval_s: float = Field(
        30.0,
        ge=0.1,
        le=3600,
        description="Self-calibration: least time between two fits (s); each runs on a worker "
        "thread over at most the newest 4000 fixes.",
    )
    self_calibration_warn_deg: float = Field(
        3.0,
        gt=0,
        le=30,
        description="Self-calibration: `/healthz` is degraded when a fitted bias differs from "
        "the one in effect by more than this (deg) and by more than 3 standard errors.",
    )
    self_calibration_max_correction_deg: float = Field(
        15.0,
        gt=0,
        le=30,
        description="Self-calibration: `apply` never moves a bias further than this from the "
        "configured `camera.*_bias_deg` (deg); a larger fit is reported, not applied.",
    )
