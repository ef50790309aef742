"""Tracking people across frames and confirming them (N hits in M frames)."""

from sard.track.tracker import (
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
