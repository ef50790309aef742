"""Self-calibration inside `sard replay`: stationary confirmed tracks feed the same joint fit
as `sard calibrate --self` (`sard.geo.stationary`, shared with the daemon); the fitted biases
are reported, never applied.

Each fix is kept as a row of the `sard geolocate` contract (the log's angles, the height above
ground the replay used, the anchor pixel, the intrinsics at the frame's size and zoom), so the
fit sees what `sard geolocate` would.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from sard.geo.intrinsics import Intrinsics
from sard.geo.stationary import (
    MAX_ROWS,
    MIN_FIXES,
    MIN_HEADING_SPAN_DEG,
    StationaryRows,
    fit_stationary,
    heading_span_deg,
)
from sard.replay.telemetry import Sample
from sard.service.pipeline import FrameOutcome

__all__ = ["MAX_ROWS", "MIN_FIXES", "MIN_HEADING_SPAN_DEG", "SelfCalRows", "fit_stationary",
           "heading_span_deg"]  # fmt: skip


class SelfCalRows(StationaryRows):
    """The replay's fixes as rows of the `sard geolocate` contract, with their track ids."""

    __slots__ = ()

    def add_frame(
        self,
        sample: Sample | None,
        outcome: FrameOutcome,
        *,
        default_gimbal_pitch_deg: float,
        heading_offset_deg: float,
        intrinsics: Intrinsics,
    ) -> None:
        """Every ok fix of one frame's outcome."""
        fixes, pose = outcome.fixes, outcome.pose
        if sample is None or fixes is None or pose is None:
            return
        for i, det in enumerate(outcome.detections):
            if fixes.ok[i]:
                self.add(sample, alt_m=pose.alt_m, box=det.box,
                         default_gimbal_pitch_deg=default_gimbal_pitch_deg,
                         heading_offset_deg=heading_offset_deg,
                         track_id=outcome.update.track_ids[i], intrinsics=intrinsics)  # fmt: skip

    def add(
        self,
        sample: Sample,
        *,
        alt_m: float,
        default_gimbal_pitch_deg: float,
        heading_offset_deg: float,
        box: Sequence[float],
        track_id: int,
        intrinsics: Intrinsics,
    ) -> None:
        """One ok fix: the sample's angles as `camera_pose` reads them, the box's anchor."""
        heading = sample.yaw_deg if not math.isnan(sample.yaw_deg) else sample.gimbal_yaw_deg
        heading += heading_offset_deg
        cam_yaw = heading
        if not math.isnan(sample.gimbal_yaw_deg):
            cam_yaw = sample.gimbal_yaw_deg + heading_offset_deg
        pose = {
            "lat": sample.lat_deg, "lon": sample.lon_deg, "alt_m": alt_m, "yaw_deg": heading,
            "pitch_deg": _or(sample.pitch_deg, 0.0), "roll_deg": _or(sample.roll_deg, 0.0),
            "gimbal_pitch_deg": _or(sample.gimbal_pitch_deg, default_gimbal_pitch_deg),
            "gimbal_yaw_deg": cam_yaw - heading,
            "gimbal_roll_deg": _or(sample.gimbal_roll_deg, 0.0),
        }  # fmt: skip
        self.add_row(pose, box=box, track_id=track_id, intrinsics=intrinsics)


def _or(x: float, default: float) -> float:
    return default if math.isnan(x) else x
