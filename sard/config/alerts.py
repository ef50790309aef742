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
