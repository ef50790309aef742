"""Self-calibration inside `sard replay`: stationary confirmed tracks feed the same joint fit
as `sard calibrate --self` (`sard.geo.selfcal`); the fitted biases are reported, never applied.

A track counts as stationary when it is confirmed, has at least `MIN_FIXES` fixes and was seen
across at least `MIN_HEADING_SPAN_DEG` of camera heading change (fewer headings cannot separate
the biases; the fit's own observability check refuses what is still degenerate). Each fix is
kept as a row of the `sard geolocate` contract (the log's angles, the height above ground the
replay used, the anchor pixel, the intrinsics at the frame's size and zoom), so the fit sees
what `sard geolocate` would.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sard.geo.engine import box_anchor
from sard.geo.intrinsics import Intrinsics
from sard.geo.observations import Calibration, Observations
from sard.geo.selfcal import UnobservableError, fit_self_calibration
from sard.replay.telemetry import Sample
from sard.service.pipeline import FrameOutcome

MIN_FIXES = 8
"""Fewest fixes of a confirmed track for it to feed the fit."""

MIN_HEADING_SPAN_DEG = 90.0
"""Least heading change (the arc that holds every heading of its fixes) of a fed track."""

MAX_ROWS = 20_000
"""Rows kept for the fit; a longer replay keeps its first ones (the fit is a report)."""


def heading_span_deg(headings: Sequence[float]) -> float:
    """The smallest arc (°) that holds every heading: 360 minus the largest gap between them."""
    if len(headings) < 2:
        return 0.0
    h = np.sort(np.mod(np.asarray(headings, dtype=np.float64), 360.0))
    gaps = np.diff(np.concatenate([h, [h[0] + 360.0]]))
    return float(360.0 - gaps.max())


@dataclass(slots=True)
class SelfCalRows:
    """The replay's fixes as rows of the `sard geolocate` contract, with their track ids."""

    anchor: str
    center_height_m: float
    values: dict[str, list[float]] = field(default_factory=dict)
    track: list[int] = field(default_factory=list)
    cameras: dict[tuple[float, ...], Intrinsics] = field(default_factory=dict)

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
        if len(self.track) >= MAX_ROWS:
            return
        heading = sample.yaw_deg if not math.isnan(sample.yaw_deg) else sample.gimbal_yaw_deg
        heading += heading_offset_deg
        cam_yaw = heading
        if not math.isnan(sample.gimbal_yaw_deg):
            cam_yaw = sample.gimbal_yaw_deg + heading_offset_deg
        pitch = sample.gimbal_pitch_deg
        u, v, _ = box_anchor([box], self.anchor, self.center_height_m)
        ins = intrinsics
        row = {
            "lat": sample.lat_deg, "lon": sample.lon_deg, "alt_m": alt_m, "yaw_deg": heading,
            "pitch_deg": _or(sample.pitch_deg, 0.0), "roll_deg": _or(sample.roll_deg, 0.0),
            "gimbal_pitch_deg": _or(pitch, default_gimbal_pitch_deg),
            "gimbal_yaw_deg": cam_yaw - heading,
            "gimbal_roll_deg": _or(sample.gimbal_roll_deg, 0.0),
            "u": float(u[0]), "v": float(v[0]), "fx": float(ins.fx[0]), "fy": float(ins.fy[0]),
            "ppx": float(ins.ppx[0]), "ppy": float(ins.ppy[0]), "width": float(ins.width[0]),
            "height": float(ins.height[0]),
        }  # fmt: skip
        for k, x in row.items():
            self.values.setdefault(k, []).append(x)
        self.track.append(track_id)
        key = (row["fx"], row["fy"], row["ppx"], row["ppy"], row["width"], row["height"])
        self.cameras.setdefault(key, intrinsics)

    def observations(self, keep: Sequence[bool]) -> Observations:
        """The kept rows, earth-framed gimbal angles (a log's are)."""
        sel = np.asarray(keep, dtype=bool)
        v = {k: np.asarray(x, dtype=np.float64)[sel] for k, x in self.values.items()}
        (one,) = self.cameras.values() if len(self.cameras) == 1 else (None,)
        if one is not None and one.distortion:
            ins = one
        else:
            ins = Intrinsics(v["fx"], v["fy"], v["ppx"], v["ppy"], v["width"], v["height"])
        n = int(sel.sum())
        return Observations(
            values=v,
            gimbal_body=np.zeros(n, dtype=bool),
            intrinsics=ins,
            track=[str(t) for t, k in zip(self.track, sel, strict=True) if k],
            row_error=np.full(n, "", dtype=object),
        )


def fit_stationary(
    rows: SelfCalRows, confirmed: Sequence[int], start: Calibration, target_height_m: float
) -> dict[str, Any] | None:
    """The fit on the stationary confirmed tracks: fitted values with standard errors, or the
    reason it was refused; None when no track qualifies."""
    tracks = np.asarray(rows.track, dtype=np.int64)
    yaw = np.asarray(rows.values.get("yaw_deg", []), dtype=np.float64)
    fed = []
    for tid in confirmed:
        sel = tracks == tid
        if sel.sum() >= MIN_FIXES and heading_span_deg(yaw[sel].tolist()) >= MIN_HEADING_SPAN_DEG:
            fed.append(tid)
    if not fed:
        return None
    distorted = any(c.distortion for c in rows.cameras.values())
    if distorted and len(rows.cameras) > 1:
        return {"tracks": fed, "refused": "a distorted lens at several sizes or zooms"}
    obs = rows.observations(np.isin(tracks, fed).tolist())
    assert obs.track is not None
    try:
        res = fit_self_calibration(obs, obs.track, start=start, target_height_m=target_height_m)
    except UnobservableError as err:
        return {"tracks": fed, "refused": str(err)}
    cal = res.calibration
    return {
        "tracks": fed,
        "n": int(res.used.sum()),
        "fitted": {p: getattr(cal, p) for p in res.fit},
        "stderr": res.stderr,
        "condition": res.condition,
        "scatter_before_m": {t.name: t.scatter_before_m for t in res.targets},
        "scatter_after_m": {t.name: t.scatter_after_m for t in res.targets},
        "applied": False,
    }


def _or(x: float, default: float) -> float:
    return default if math.isnan(x) else x
