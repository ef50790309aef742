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
