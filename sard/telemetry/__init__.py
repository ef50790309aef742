"""The autopilot link in: `TelemetryHub` (MAVSDK 4) and `pose_at` over a ring buffer."""

from sard.telemetry.buffer import Pose, PoseBuffer, PoseUnavailable
from sard.telemetry.hub import TelemetryHub
from sard.telemetry.state import LinkDown, LinkState, StreamState

__all__ = [
    "LinkDown",
    "LinkState",
    "Pose",
    "PoseBuffer",
    "PoseUnavailable",
    "StreamState",
    "TelemetryHub",
]
