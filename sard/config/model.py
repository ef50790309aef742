"""The root of sard's config: one section per pipeline stage."""

from __future__ import annotations

from pydantic import Field

from sard.config.alerts import AlertsConfig
from sard.config.base import Section
from sard.config.camera import CameraConfig
from sard.config.detect import DetectConfig
from sard.config.geo import GeoConfig
from sard.config.link import MavlinkConfig, TelemetryConfig
from sard.config.mqtt import MqttConfig
from sard.config.service import HealthConfig, ServiceConfig
from sard.config.tak import TakConfig
from sard.config.track import TrackConfig


class SardConfig(Section):
    """Everything `sard run` needs; every section may be omitted and then takes its defaults."""

    service: ServiceConfig = Field(default_factory=ServiceConfig, description="Process settings.")
    camera: CameraConfig = Field(default_factory=CameraConfig, description="Frame source.")
    detect: DetectConfig = Field(default_factory=DetectConfig, description="Person detector.")
    geo: GeoConfig = Field(default_factory=GeoConfig, description="Geolocation.")
    telemetry: TelemetryConfig = Field(
        default_factory=TelemetryConfig, description="Autopilot link."
    )
    mavlink: MavlinkConfig = Field(default_factory=MavlinkConfig, description="Messages out.")
    track: TrackConfig = Field(default_factory=TrackConfig, description="Tracking.")
    alerts: AlertsConfig = Field(default_factory=AlertsConfig, description="Webhook alerts.")
    health: HealthConfig = Field(default_factory=HealthConfig, description="Health endpoint.")
    tak: TakConfig = Field(default_factory=TakConfig, description="Cursor-on-Target to TAK.")
    mqtt: MqttConfig = Field(default_factory=MqttConfig, description="MQTT for a fleet.")
