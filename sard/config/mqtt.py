"""`[mqtt]`: the fleet publisher (`sard.mqtt`). The broker password is never here."""

from __future__ import annotations

import re

from pydantic import Field, field_validator

from sard.config.base import Section

VEHICLE_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
"""Topic-safe: no ``/``, ``+``, ``#``, spaces or control characters (an MQTT topic level)."""


class MqttConfig(Section):
    """Publishes status, persons and snapshots to an MQTT broker (off by default)."""

    enabled: bool = Field(False, description="Publish to the broker below.")
    host: str = Field(
        "127.0.0.1", min_length=1, max_length=253, description="The broker's host name or address."
    )
    port: int = Field(1883, ge=1, le=65535, description="The broker's TCP port (8883 for TLS).")
    username: str | None = Field(
        None,
        max_length=256,
        description="Broker user; the password comes from `$SARD_MQTT_PASSWORD` or "
        "`$CREDENTIALS_DIRECTORY/mqtt_password`.",
    )
    tls: bool = Field(False, description="TLS to the broker (the system's CA certificates).")
    ca_file: str | None = Field(
        None, max_length=4096, description="A CA bundle for the broker's certificate (with tls)."
    )
    client_id: str | None = Field(
        None,
        max_length=64,
        description="MQTT client id; none = `sard-<vehicle>` (a fixed id keeps the broker's "
        "session across reconnects).",
    )
    vehicle_id: str | None = Field(
        None,
        description="The topic level `sard/<vehicle>/…` ([A-Za-z0-9_-], ≤ 64); none = "
        "`sysid-<N>` from the autopilot's MAVLink system id, once the link is up.",
    )
    keepalive_s: int = Field(30, ge=5, le=3600, description="MQTT keepalive (s).")
    person_interval_s: float = Field(
        1.0, ge=0, le=3600, description="At most one `person` message per track this often (s)."
    )
    snapshot_interval_s: float = Field(
        10.0,
        ge=0,
        le=86400,
        description="At most one `snapshot` JPEG per track this often (s).",
    )
    max_queued: int = Field(
        10000,
        ge=10,
        le=1_000_000,
        description="Messages kept on disk while the broker is down; beyond, the oldest go "
        "(counted).",
    )
    retry_max_s: float = Field(30.0, gt=0, le=3600, description="Reconnect backoff cap (s).")

    @field_validator("vehicle_id")
    @classmethod
    def _topic_safe(cls, value: str | None) -> str | None:
        if value is not None and not VEHICLE_ID.fullmatch(value):
            raise ValueError("must be 1–64 of A–Z, a–z, 0–9, _ and - (one MQTT topic level)")
        return value
