"""Autopilot telemetry over MAVSDK 4: a time-indexed pose buffer and `pose_at(t)`."""
