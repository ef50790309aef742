"""Self-calibration in flight (``[geo] self_calibration``): confirmed tracks that look
stationary feed the fit of `sard calibrate --self` (`sard.geo.stationary`, shared with
`sard replay`); the fitted biases are reported, and with ``apply`` used from then on.

The tracking stage hands every frame's outcome to `SelfCalibration.add` (cheap: one row per ok
fix, the newest `MAX_ROWS` kept); `SelfCalibration.run`, a task of its own, fits a snapshot on a
worker thread at most every ``self_calibration_interval_s``, so tracking never waits for a fit.
Rows hold each pose's angles with the biases in effect taken out, so every fit estimates the
whole biases (from the configured ones), not a correction of the last applied fit. ``apply``
takes one fit, once: the first whose every standard error is under
``self_calibration_max_se_deg`` and that moves no bias more than
``self_calibration_max_correction_deg`` from the configured one; a refused fit is never applied.
"""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from typing import Any

import structlog

from sard.config import SardConfig
from sard.geo.observations import Calibration
from sard.geo.stationary import StationaryRows, earth_angles, fit_stationary
from sard.health import Metrics
from sard.service.pipeline import FrameOutcome, FrameProcessor

log = structlog.get_logger("sard.service")

MAX_ROWS = 4000
"""Fixes one fit sees at most (the newest): a fit then takes well under a second of CPU."""

MAX_TRACKS = 256
"""Confirmed track ids remembered as candidates (the oldest go first)."""

ANGLES = {"gimbal_pitch_bias_deg": "gimbal pitch", "heading_bias_deg": "heading"}
"""The fitted biases and how the health and the metrics name them."""


@dataclass(frozen=True, slots=True)
class SelfCalStatus:
    """What `sard.service.health.self_calibration_health` judges: the last fit (None: no
    track qualified yet), the biases in effect, and why ``apply`` did not take the fit."""

    fit: dict[str, Any] | None
    in_effect: Calibration
    applied: bool
    not_applied: str | None
    warn_deg: float


class SelfCalibration:
    """Rows of the stationary candidates, the periodic fit, and the decision to apply it."""

    def __init__(self, config: SardConfig, metrics: Metrics) -> None:
        geo, cam = config.geo, config.camera
        self.mode = geo.self_calibration
        self._geo = geo
        self._metrics = metrics
        self.configured = Calibration(
            cam.gimbal_pitch_bias_deg, cam.heading_bias_deg, cam.alt_scale
        )
        self.in_effect = self.configured
        self.rows = StationaryRows(geo.anchor, geo.center_height_m, max_rows=MAX_ROWS)
        self._confirmed: dict[int, None] = {}
        self._fresh = 0
        self.fit: dict[str, Any] | None = None
        self.applied = False
        self.not_applied: str | None = None
        self._said: str | None = None

    @property
    def enabled(self) -> bool:
        return self.mode != "off"

    def add(
        self, outcome: FrameOutcome, processor: FrameProcessor, width: int, height: int
    ) -> None:
        """The frame's ok fixes as rows, and its confirmed tracks as candidates."""
        fixes, pose = outcome.fixes, outcome.pose
        if not self.enabled or fixes is None or pose is None:
            return
        for track in outcome.update.hit:
            if track.confirmed and track.track_id not in self._confirmed:
                self._confirmed[track.track_id] = None
                if len(self._confirmed) > MAX_TRACKS:
                    del self._confirmed[next(iter(self._confirmed))]
        if not fixes.ok.any():
            return
        yaw, pitch, roll = earth_angles(pose.orientation, pose.calibration)
        row = {"lat": pose.lat_deg, "lon": pose.lon_deg, "alt_m": pose.alt_m, "yaw_deg": yaw,
               "pitch_deg": 0.0, "roll_deg": 0.0, "gimbal_pitch_deg": pitch,
               "gimbal_yaw_deg": 0.0, "gimbal_roll_deg": roll}  # fmt: skip
        intrinsics = processor.intrinsics(width, height)
        for i, det in enumerate(outcome.detections):
            if fixes.ok[i]:
                if len(self.rows) >= MAX_ROWS:
                    self.rows.keep_last(MAX_ROWS * 3 // 4)
                self.rows.add_row(row, box=det.box, track_id=outcome.update.track_ids[i],
                                  intrinsics=intrinsics)  # fmt: skip
                self._fresh += 1

    def tasks(self, processor: FrameProcessor) -> dict[str, Coroutine[Any, Any, None]]:
        """The daemon's task for `run`, none while ``off``."""
        return {"self-calibration": self.run(processor)} if self.enabled else {}

    async def run(self, processor: FrameProcessor) -> None:
        """Fit every ``self_calibration_interval_s`` while new fixes came in; apply per mode."""
        while True:
            await asyncio.sleep(self._geo.self_calibration_interval_s)
            if not self._fresh or not self._confirmed:
                continue
            chosen = self.settle(await asyncio.to_thread(self.job()))
            if chosen is not None:
                processor.recalibrate(chosen)

    def job(self) -> Callable[[], dict[str, Any] | None]:
        """The fit of a snapshot of the rows (taken now, on the loop), to run on a thread."""
        self._fresh = 0
        geo = self._geo
        return functools.partial(
            fit_stationary, self.rows.copy(), list(self._confirmed), self.configured,
            geo.center_height_m if geo.anchor == "center" else 0.0,
            min_fixes=geo.self_calibration_min_fixes,
            min_span_deg=geo.self_calibration_min_heading_span_deg,
        )  # fmt: skip

    def settle(self, result: dict[str, Any] | None) -> Calibration | None:
        """Take one fit's result: log, metrics, and the calibration to apply (or None)."""
        if result is None:
            return None
        self.fit = result
        refused = result.get("refused")
        if refused is not None:
            self._metrics.self_calibration_fits.labels(outcome="refused").inc()
            if refused != self._said:
                log.info("self_calibration_refused", reason=refused, tracks=result["tracks"])
            self._said = refused
            return None
        self._said = None
        self._metrics.self_calibration_fits.labels(outcome="fitted").inc()
        fitted, se = result["fitted"], result["stderr"]
        for p, name in ANGLES.items():
            label = name.replace(" ", "_")
            self._metrics.self_calibration_bias.labels(parameter=label).set(fitted[p])
            self._metrics.self_calibration_stderr.labels(parameter=label).set(se[p])
        log.info("self_calibration_fitted", tracks=result["tracks"], fixes=result["n"],
                 **{p: round(fitted[p], 3) for p in ANGLES},
                 **{f"{p}_se": round(se[p], 3) for p in ANGLES}, mode=self.mode)  # fmt: skip
        if self.mode != "apply" or self.applied:
            return None
        self.not_applied = self._refusal(fitted, se)
        if self.not_applied is not None:
            return None
        self.in_effect = Calibration(
            fitted["gimbal_pitch_bias_deg"], fitted["heading_bias_deg"], self.configured.alt_scale
        )
        self.applied = True
        result["applied"] = True
        self._metrics.self_calibration_applied.set(1)
        log.info("self_calibration_applied", **{p: round(fitted[p], 3) for p in ANGLES},
                 configured={p: getattr(self.configured, p) for p in ANGLES})  # fmt: skip
        return self.in_effect

    def _refusal(self, fitted: dict[str, float], se: dict[str, float]) -> str | None:
        """Why ``apply`` does not take this fit, or None."""
        bound = self._geo.self_calibration_max_se_deg
        loose = [f"{ANGLES[p]} ± {se[p]:.2f}°" for p in ANGLES if not se[p] < bound]
        if loose:
            return f"standard error above {bound:g}°: {', '.join(loose)}"
        most = self._geo.self_calibration_max_correction_deg
        far = [
            f"{ANGLES[p]} {fitted[p] - getattr(self.configured, p):+.1f}°"
            for p in ANGLES
            if abs(fitted[p] - getattr(self.configured, p)) > most
        ]
        return f"correction beyond ±{most:g}°: {', '.join(far)}" if far else None

    def status(self) -> SelfCalStatus | None:
        """For the health (None while ``off``)."""
        if not self.enabled:
            return None
        return SelfCalStatus(self.fit, self.in_effect, self.applied, self.not_applied,
                             self._geo.self_calibration_warn_deg)  # fmt: skip
