"""`[service]` and `[health]`: process-wide settings."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from sard.config.base import Section


class ServiceConfig(Section):
    """State directory and logging of the daemon."""

    state_dir: str | None = Field(
        None,
        max_length=4096,
        description="Outbox, alert files and model store; none = `$STATE_DIRECTORY`, then the "
        "XDG data dir.",
    )
    log_level: Literal["debug", "info", "warning", "error"] = Field(
        "info", description="Minimum log level."
    )
    stop_timeout_s: float = Field(
        10.0, gt=0, le=120, description="Graceful stop deadline after SIGTERM (s)."
    )


class HealthConfig(Section):
    """The local health and metrics endpoint; it binds loopback only."""

    host: str = Field("127.0.0.1", description="Bind address; only loopback is allowed.")
    port: int = Field(8787, ge=0, le=65535, description="TCP port of `/healthz` and `/metrics`.")
    min_free_mb: float = Field(
        50.0, ge=0, le=1e6, description="Outbox disk below this much free space is unhealthy."
    )

    @field_validator("host")
    @classmethod
    def _loopback(cls, value: str) -> str:
        if value not in {"127.0.0.1", "::1", "localhost"}:
            raise ValueError("must be a loopback address (127.0.0.1, ::1 or localhost)")
        return value
