"""A located person and a drone pose for the CoT tests."""

from __future__ import annotations

from sard.alerts.payload import DronePose, Fix
from sard.integrations.cot import Person

DRONE = DronePose(47.3977, 8.5456, 500.0, 15.0, 92.5)
NOW = 1_800_000_000.0


def person(track_id: int = 3, sigma_m: float = 4.0, lat: float = 47.39771) -> Person:
    """Track ``track_id`` seen 0.4 s before `NOW`, 1-σ ``sigma_m``, near `DRONE`."""
    return Person(track_id, Fix(lat, 8.54561, sigma_m, "flat-home"), 0.87, NOW - 0.4, DRONE,
                  "yolo sha256:0123456789ab")  # fmt: skip
