"""`[alerts]`: the webhook alert and its durable outbox. The signing secret is never here."""

from __future__ import annotations

from typing import Literal

from pydantic import AnyHttpUrl, Field

from sard.config.base import Section


class AlertsConfig(Section):
    """Where alerts go; the secret comes from `$SARD_WEBHOOK_SECRET` or the credentials dir."""

    webhook_url: AnyHttpUrl | None = Field(
        None, description="Endpoint for the signed alert POST; none = STATUSTEXT and files only."
    )
    policy: Literal["once_per_session", "per_target"] = Field(
        "once_per_session", description="One webhook per session, or one per confirmed track."
    )
    timeout_s: float = Field(10.0, gt=0, le=300, description="HTTP timeout per delivery (s).")
    retry_initial_s: float = Field(1.0, gt=0, le=600, description="First retry delay (s).")
    retry_max_s: float = Field(300.0, gt=0, le=86400, description="Retry delay cap (s).")
    image: Literal["base64", "multipart", "none"] = Field(
        "base64", description="How the annotated JPEG travels with the alert."
    )
    jpeg_quality: int = Field(85, ge=30, le=100, description="JPEG quality of the annotated frame.")
    image_max_px: int = Field(
        1600,
        ge=160,
        le=8192,
        description="The annotated JPEG is shrunk to at most this width (px).",
    )
    session_resume_s: float = Field(
        3600.0,
        ge=0,
        le=86400,
        description="A session left open by a crash is resumed when the vehicle is armed again "
        "within this many seconds of its start (0 = never resume).",
    )
    geocode: bool = Field(
        True,
        description="Name the nearest place (offline GeoNames; ~150 MB of memory, ~2 s to load).",
    )
    require_in_air: bool = Field(
        True,
        description="Withhold the alert (and the ROI/waypoint) while the autopilot reports the "
        "vehicle on the ground (EXTENDED_SYS_STATE landed state; ignored where none is reported).",
    )
    min_height_m: float = Field(
        5.0,
        ge=0,
        le=500,
        description="Withhold the alert while the vehicle is below this height above home (m; "
        "0 = off): the launch crew is who the camera sees on the way up.",
    )
    exclusion_radius_m: float = Field(
        30.0,
        ge=0,
        le=5000,
        description="Withhold the alert for a person whose fused fix may lie within this radius "
        "of home or the take-off point: distance − 2·sigma_m < radius (m; 0 = off).",
    )
