"""The autopilot link in: `TelemetryHub` (MAVSDK 4) and `pose_at` over a ring buffer."""

from sard.telemetry.buffer import Pose, PoseBuffer, PoseUnavailable
from sard.telemetry.hub import LinkDown, LinkState, StreamState, TelemetryHub

__all__ = [
    "LinkDown",
    "LinkState",
    "Pose",
    "PoseBuffer",
    "PoseUnavailable",
    "StreamState",
    "TelemetryHub",
]
