"""One frame's way through sard: detections + camera pose → ground fixes → tracks.

This is the pure core shared by the daemon (`sard.service.daemon`) and the offline replay: no
I/O, no clock, no asyncio. The daemon feeds it live poses from the telemetry hub, the replay
feeds poses parsed from a DJI .SRT; both get the same fixes, tracks and confirmations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from sard.camera import Frame
from sard.config import SardConfig
from sard.detect.detector import DetectResult
from sard.detect.masks import masked
from sard.detect.postprocess import Detection
from sard.geo.engine import Geolocator
from sard.geo.fix import Fixes, with_timing
from sard.geo.frames import Orientation
from sard.geo.fusion import Scatter, fuse_fixes, scatter_test
from sard.geo.intrinsics import Intrinsics
from sard.geo.observations import Calibration
from sard.track import FrameResult, GroundPoint, Observation, Track, Tracker

MAX_CONFIRMED_KEPT = 1000


UNCALIBRATED = Calibration()
"""No biases: a pose built without a `Geolocator` (tests, the demo)."""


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
    calibration: Calibration = UNCALIBRATED
    """The biases ``orientation`` was built with (the self-calibration takes them out)."""


@dataclass(frozen=True, slots=True)
class DroneAt:
    """Where the vehicle was at a frame that has no camera pose (a gimbal not reporting, a GPS
    fix too poor…): what a person confirmed there is reported with instead of a fix."""

    lat_deg: float
    lon_deg: float
    alt_rel_m: float
    alt_amsl_m: float
    heading_deg: float | None = None

    @classmethod
    def of_pose(cls, pose: CameraPose | None) -> DroneAt | None:
        """Where the drone was at a frame whose pose made no fix (a ray above the horizon)."""
        if pose is None:
            return None
        return cls(pose.lat_deg, pose.lon_deg, math.nan, pose.alt_amsl_m, pose.heading_deg)


@dataclass(frozen=True, slots=True)
class Detected:
    """One frame through the detector, as the daemon's tracking stage takes it: its pose, or
    why there is none and where the drone was, and its zoom (the focal-length factor of the
    MAVLink camera's announced field of view at the frame's time; 1 without one)."""

    frame: Frame
    pose: CameraPose | None
    refusal: str | None
    drone: DroneAt | None
    result: DetectResult
    zoom: float = 1.0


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
    newly_disagreeing: list[Track] = field(default_factory=list)
    """Confirmed tracks whose fixes began to scatter far beyond their 1-σ in this frame."""
    zoom: float = 1.0
    """The focal-length factor this frame was geolocated with (a DJI SRT's, a MAVLink
    camera's announced FOV: `FrameProcessor.at_size`)."""

    def why_no_fix(self, track_id: int) -> str:
        """Why this frame gave the track's detection no fix: the pose's refusal (``no pose:
        gimbal: no sample received``), else the fix's status (``no_intersection``…)."""
        if self.refusal is not None:
            return self.refusal
        ids = self.update.track_ids
        if self.fixes is not None and track_id in ids:
            return self.fixes.status_text()[ids.index(track_id)]
        return "no fix"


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
    sources = {p.terrain for p in points}
    terrain = sources.pop() if len(sources) == 1 else "mixed"
    return GroundPoint(fused.lat, fused.lon, fused.cov, fused.sigma_m, terrain)


def track_scatter(track: Track, common_sigma_m: float) -> Scatter | None:
    """`scatter_test` of a track's fixes about its fused fix (None before there is one)."""
    fused = track.fused
    if fused is None or len(track.fixes) < 2:
        return None
    return scatter_test(
        [p.lat_deg for p in track.fixes],
        [p.lon_deg for p in track.fixes],
        np.stack([p.cov_ne for p in track.fixes]),
        fused.lat_deg,
        fused.lon_deg,
        common_sigma_m=common_sigma_m,
    )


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
        self.disagreeing: dict[int, Scatter] = {}
        """Live confirmed tracks whose fixes disagree now (`scatter_test`), by track id."""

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

    def recalibrate(self, calibration: Calibration) -> None:
        """Fix with these biases from now on (the in-flight self-calibration's ``apply``)."""
        self.geolocator = replace(self.geolocator, calibration=calibration)
        self._by_size.clear()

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
            pose.lat_deg, pose.lon_deg, pose.alt_m, boxes, pose.orientation,
            alt_amsl_m=pose.alt_amsl_m,
        )  # fmt: skip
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
                    None if fixes.terrain is None else str(fixes.terrain[i]),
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
            masked=found - len(detections), newly_disagreeing=self._check_scatter(update),
            zoom=zoom,
        )  # fmt: skip

    def _check_scatter(self, update: FrameResult) -> list[Track]:
        """Re-test the confirmed tracks hit in this frame; those newly flagged."""
        for tid in update.dropped:
            self.disagreeing.pop(tid, None)
        newly = []
        for track in update.hit:
            if not track.confirmed:
                continue
            scatter = track_scatter(track, self._cfg.geo.sigma_gps_m)
            if scatter is not None and scatter.disagree:
                if track.track_id not in self.disagreeing:
                    newly.append(track)
                self.disagreeing[track.track_id] = scatter
            else:
                self.disagreeing.pop(track.track_id, None)
        return newly
