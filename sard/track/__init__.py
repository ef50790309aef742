"""Tracking people across frames and confirming them (N hits in M frames)."""

from sard.track.tracker import (
    HELD_HINT,
    Box,
    FrameResult,
    FuseFn,
    GroundPoint,
    Observation,
    Track,
    Tracker,
    ground_distance_m,
    iou,
    preload_solver,
)

__all__ = [
    "HELD_HINT",
    "Box",
    "FrameResult",
    "FuseFn",
    "GroundPoint",
    "Observation",
    "Track",
    "Tracker",
    "ground_distance_m",
    "iou",
    "preload_solver",
]
