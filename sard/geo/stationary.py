"""Stationary tracks as calibration targets: the fixes kept as rows of the `sard geolocate`
contract, and the fit of `sard.geo.selfcal` on the tracks that qualify.

Shared by `sard replay` (`sard.replay.selfcal`, rows from the flight log's angles) and the
daemon (`sard.service.selfcal`, rows from each frame's camera pose). A track qualifies when it
is confirmed, has at least ``min_fixes`` fixes and was seen across at least ``min_span_deg`` of
camera heading change (fewer headings cannot separate the biases; the fit's own observability
check refuses what is still degenerate).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sard.geo.engine import box_anchor
from sard.geo.frames import Orientation
from sard.geo.intrinsics import Intrinsics
from sard.geo.observations import Calibration, Observations
from sard.geo.selfcal import UnobservableError, fit_self_calibration

MIN_FIXES = 8
"""Fewest fixes of a confirmed track for it to feed the fit."""

MIN_HEADING_SPAN_DEG = 90.0
"""Least heading change (the arc that holds every heading of its fixes) of a fed track."""

MAX_ROWS = 20_000
"""Rows kept for the fit by default (a replay keeps its first ones: the fit is a report)."""

POSE_COLUMNS = ("lat", "lon", "alt_m", "yaw_deg", "pitch_deg", "roll_deg", "gimbal_pitch_deg",
                "gimbal_yaw_deg", "gimbal_roll_deg")  # fmt: skip
"""What a row needs of the camera's pose (`StationaryRows.add_row`)."""


def heading_span_deg(headings: Sequence[float]) -> float:
    """The smallest arc (°) that holds every heading: 360 minus the largest gap between them."""
    if len(headings) < 2:
        return 0.0
    h = np.sort(np.mod(np.asarray(headings, dtype=np.float64), 360.0))
    gaps = np.diff(np.concatenate([h, [h[0] + 360.0]]))
    return float(360.0 - gaps.max())


def earth_angles(orientation: Orientation, calibration: Calibration) -> tuple[float, float, float]:
    """Earth-frame camera yaw, pitch and roll (°, ``Rz·Ry·Rx``) of the first orientation with
    ``calibration``'s angle biases taken out (`Orientation.with_bias` undone), so that a fit
    from these angles returns whole biases, not a correction of the ones in effect.

    A stabilised gimbal's roll is ~0, where adding a bias to these angles and
    `Orientation.with_bias` agree; at the nadir the yaw is the image-up heading (roll 0).
    """
    raw = orientation.with_bias(
        heading_deg=-calibration.heading_bias_deg, pitch_deg=-calibration.gimbal_pitch_bias_deg
    ).matrix[0]
    fwd = raw[:, 0]
    cos_pitch = float(np.hypot(fwd[0], fwd[1]))
    pitch = float(np.degrees(np.arctan2(-fwd[2], cos_pitch)))
    if cos_pitch < 1e-9:  # gimbal lock: yaw from the right axis, no roll
        return float(np.degrees(np.arctan2(-raw[0, 1], raw[1, 1]))), pitch, 0.0
    yaw = float(np.degrees(np.arctan2(fwd[1], fwd[0])))
    roll = float(np.degrees(np.arctan2(raw[2, 1], raw[2, 2])))
    return yaw, pitch, roll


@dataclass(slots=True)
class StationaryRows:
    """Fixes as rows of the `sard geolocate` contract (earth-framed gimbal angles), with their
    track ids; at most ``max_rows`` are taken (`keep_last` trims a long flight's oldest)."""

    anchor: str
    center_height_m: float
    max_rows: int = MAX_ROWS
    values: dict[str, list[float]] = field(default_factory=dict)
    track: list[int] = field(default_factory=list)
    cameras: dict[tuple[float, ...], Intrinsics] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.track)

    def add_row(
        self,
        pose: Mapping[str, float],
        *,
        box: Sequence[float],
        track_id: int,
        intrinsics: Intrinsics,
    ) -> None:
        """One ok fix: the pose's `POSE_COLUMNS`, the box's anchor, the frame's intrinsics."""
        if len(self.track) >= self.max_rows:
            return
        u, v, _ = box_anchor([box], self.anchor, self.center_height_m)
        ins = intrinsics
        row = {
            **{k: float(pose[k]) for k in POSE_COLUMNS},
            "u": float(u[0]), "v": float(v[0]), "fx": float(ins.fx[0]), "fy": float(ins.fy[0]),
            "ppx": float(ins.ppx[0]), "ppy": float(ins.ppy[0]), "width": float(ins.width[0]),
            "height": float(ins.height[0]),
        }  # fmt: skip
        for k, x in row.items():
            self.values.setdefault(k, []).append(x)
        self.track.append(track_id)
        key = (row["fx"], row["fy"], row["ppx"], row["ppy"], row["width"], row["height"])
        self.cameras.setdefault(key, intrinsics)

    def keep_last(self, n: int) -> None:
        """Drop all but the newest ``n`` rows."""
        if len(self.track) > n:
            cut = len(self.track) - n
            self.track = self.track[cut:]
            self.values = {k: x[cut:] for k, x in self.values.items()}

    def copy(self) -> StationaryRows:
        """A snapshot another thread may fit while this one goes on growing."""
        return StationaryRows(
            self.anchor, self.center_height_m, self.max_rows,
            {k: list(x) for k, x in self.values.items()}, list(self.track), dict(self.cameras),
        )  # fmt: skip

    def observations(self, keep: Sequence[bool]) -> Observations:
        """The kept rows, earth-framed gimbal angles."""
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
    rows: StationaryRows,
    confirmed: Sequence[int],
    start: Calibration,
    target_height_m: float,
    *,
    min_fixes: int = MIN_FIXES,
    min_span_deg: float = MIN_HEADING_SPAN_DEG,
) -> dict[str, Any] | None:
    """The fit on the stationary confirmed tracks: fitted values with standard errors, or the
    reason it was refused; None when no track qualifies."""
    tracks = np.asarray(rows.track, dtype=np.int64)
    yaw = np.asarray(rows.values.get("yaw_deg", []), dtype=np.float64)
    fed = []
    for tid in confirmed:
        sel = tracks == tid
        if sel.sum() >= min_fixes and heading_span_deg(yaw[sel].tolist()) >= min_span_deg:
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
