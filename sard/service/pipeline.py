"""One frame's way through sard: detections + camera pose → ground fixes → tracks.

This is the pure core shared by the daemon (`sard.service.daemon`) and the offline replay: no
I/O, no clock, no asyncio. The daemon feeds it live poses from the telemetry hub, the replay
feeds poses parsed from a DJI .SRT; both get the same fixes, tracks and confirmations.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from sard.config import SardConfig
from sard.detect.masks import masked
from sard.detect.postprocess import Detection
from sard.geo.engine import Geolocator
from sard.geo.fix import Fixes, with_timing
from sard.geo.frames import Orientation
from sard.geo.fusion import fuse_fixes
from sard.geo.intrinsics import Intrinsics
from sard.track import FrameResult, GroundPoint, Observation, Track, Tracker

MAX_CONFIRMED_KEPT = 1000


@dataclass(frozen=True, slots=True)
class CameraPose:
    """Where the camera was and how it looked when a frame was captured.

    ``alt_m`` is the height above the ground under the target (the datum already applied);
    ``orientation`` maps the camera mount (forward, right, down) to NED, calibration biases
    already applied. ``lat_deg``/``lon_deg``/``heading_deg``/``alt_amsl_m`` also go into alerts.
    """

    t: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    orientation: Orientation
    heading_deg: float
    alt_amsl_m: float = float("nan")
    velocity_ne: tuple[float, float] = (0.0, 0.0)
    """Ground velocity (m/s) and the camera's turn rate about down (deg/s) at ``t``: what an
    uncertain frame time (``camera.latency_sigma_s``) costs each fix."""
    turn_rate_dps: float = 0.0


@dataclass(frozen=True, slots=True)
class FrameOutcome:
    """Everything one frame produced; ``refusal`` says why no fix was made (e.g. stale pose)."""

    t: float
    detections: list[Detection]
    fixes: Fixes | None
    update: FrameResult
    """The tracker's view: ``update.track_ids[i]`` is detection i's track."""
    pose: CameraPose | None
    refusal: str | None = None
    masked: int = 0
    """Detections dropped by ``detect.masks`` before tracking (not in ``detections``)."""


def fuse_points(
    points: Sequence[GroundPoint], gate_chi2: float, common_sigma_m: float
) -> GroundPoint | None:
    """The geo engine's robust fusion, in the tracker's terms."""
    if not points:
        return None
    fused = fuse_fixes(
        [p.lat_deg for p in points],
        [p.lon_deg for p in points],
        np.stack([p.cov_ne for p in points]),
        gate_chi2=gate_chi2,
        common_sigma_m=common_sigma_m,
    )
    if fused.n_used == 0:
        return None
    return GroundPoint(fused.lat, fused.lon, fused.cov, fused.sigma_m)


class FrameProcessor:
    """Turns (detections, pose) per frame into fixes and track updates."""

    def __init__(self, config: SardConfig, tracker: Tracker | None = None) -> None:
        self._cfg = config
        geo = config.geo
        self.geolocator = Geolocator.from_config(geo, config.camera)
        self.tracker = tracker or Tracker(
            config.track,
            fuse=lambda pts: fuse_points(pts, geo.fusion_gate_chi2, geo.fusion_common_sigma_m),
        )
        self._by_size: dict[tuple[int, int, float], Geolocator] = {}
        self.confirmed: dict[int, Track] = {}
        """Every track confirmed so far, also after the tracker dropped it (for reports)."""

    def at_size(self, width: int, height: int, zoom: float = 1.0) -> Geolocator:
        """The geolocator for frames of this size (focal lengths scale with the image) and
        zoom (focal lengths × ``zoom`` about the same principal point: a digital zoom crops
        the centre)."""
        key = (width, height, round(zoom, 4))
        if key not in self._by_size:
            if len(self._by_size) >= 64:
                self._by_size.clear()  # a zoom lever sweeping through values: stay bounded
            cam, base = self._cfg.camera, self.geolocator
            ins = base.intrinsics
            if (width, height) != (cam.width, cam.height):
                sx, sy = width / cam.width, height / cam.height
                ins = replace(
                    ins,
                    fx=ins.fx * sx, fy=ins.fy * sy, ppx=ins.ppx * sx, ppy=ins.ppy * sy,
                    width=ins.width * sx, height=ins.height * sy,
                )  # fmt: skip
            if key[2] != 1.0:
                ins = replace(ins, fx=ins.fx * key[2], fy=ins.fy * key[2])
            self._by_size[key] = replace(base, intrinsics=ins)
        return self._by_size[key]

    def intrinsics(self, width: int, height: int, zoom: float = 1.0) -> Intrinsics:
        return self.at_size(width, height, zoom).intrinsics

    def geolocate(
        self,
        detections: Sequence[Detection],
        pose: CameraPose,
        width: int,
        height: int,
        zoom: float = 1.0,
    ) -> Fixes:
        boxes = np.array([d.box for d in detections], dtype=np.float64).reshape(-1, 4)
        fixes = self.at_size(width, height, zoom).fix_boxes(
            pose.lat_deg, pose.lon_deg, pose.alt_m, boxes, pose.orientation
        )
        return with_timing(
            fixes, velocity_ne=pose.velocity_ne, turn_rate_dps=pose.turn_rate_dps,
            sigma_t_s=self._cfg.camera.latency_sigma_s,
        )  # fmt: skip

    def process(
        self,
        t: float,
        *,
        width: int,
        height: int,
        detections: Sequence[Detection],
        pose: CameraPose | None,
        refusal: str | None = None,
        zoom: float = 1.0,
    ) -> FrameOutcome:
        """Drop masked detections (``detect.masks``), geolocate (when a pose is given) and
        track the rest."""
        found = len(detections)
        masks = self._cfg.detect.masks
        if masks:
            detections = [d for d in detections if not masked(d.box, width, height, masks)]
        fixes = (
            self.geolocate(detections, pose, width, height, zoom) if pose and detections else None
        )
        observations = []
        for i, det in enumerate(detections):
            point = None
            if fixes is not None and fixes.ok[i]:
                point = GroundPoint(
                    float(fixes.est_lat[i]), float(fixes.est_lon[i]),
                    fixes.cov[i].copy(), float(fixes.sigma_m[i]),
                )  # fmt: skip
            observations.append(Observation(det.box, det.score, point))
        update = self.tracker.update(t, observations)
        for track in update.newly_confirmed:
            self.confirmed[track.track_id] = track
            if len(self.confirmed) > MAX_CONFIRMED_KEPT:
                del self.confirmed[next(iter(self.confirmed))]
        return FrameOutcome(
            t=t, detections=list(detections), fixes=fixes,
            update=update, pose=pose, refusal=refusal if pose is None else None,
            masked=found - len(detections),
        )  # fmt: skip
