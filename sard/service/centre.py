"""A MAVLink camera's own image centre (CAMERA_FOV_STATUS ``lat/lon_image``) against sard's.

A gimbal camera on MAVLink (Siyi, Gremsy, a PX4 camera manager) says where its optical axis
meets the ground, from its own gimbal and the vehicle's position; sard finds the same point
from the telemetry and ``[camera]`` (mount, gimbal frame, biases) with the geolocation every fix
uses. A wrong ``camera.mount``, a misread gimbal frame or a heading offset moves every fix, and
shows here as the two centres apart. Neither is known to be right (a camera's estimate assumes
flat ground), so a disagreement beyond ``camera.centre_check_m`` plus a tenth of the range only
degrades the ``centre`` health check and is logged once per episode (``camera_centre_disagrees``).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass

import structlog

from sard.earth import LatLon, distance_m
from sard.geo.engine import Geolocator
from sard.health import Check
from sard.service.poses import camera_pose
from sard.telemetry.buffer import PoseUnavailable
from sard.telemetry.hub import TelemetryHub

log = structlog.get_logger("sard.service")

PERIOD_S = 1.0
STALE_S = 5.0
"""A camera centre older than this is no longer compared (the check goes away)."""
RANGE_FRACTION = 0.1
"""Allowed on top of the threshold, per metre of range: at a shallow look a degree of pitch
moves the centre by metres per metre."""


@dataclass(frozen=True, slots=True)
class CentreComparison:
    distance_m: float
    """Between the camera's centre on the ground and sard's."""
    range_m: float
    """From below the camera to sard's centre."""

    def allowed_m(self, threshold_m: float) -> float:
        return threshold_m + RANGE_FRACTION * self.range_m

    def disagrees(self, threshold_m: float) -> bool:
        return self.distance_m > self.allowed_m(threshold_m)


def sard_centre(
    hub: TelemetryHub, geolocator: Geolocator, camera: tuple[float, LatLon]
) -> CentreComparison | None:
    """Where sard puts the optical axis (the principal point) on the ground at the time of
    ``camera`` (when, the camera's own centre), compared with it; None without a pose or a
    fix there."""
    t, theirs = camera
    try:
        pose = camera_pose(hub.pose_at(t), geolocator)
    except PoseUnavailable:
        return None
    ins = geolocator.intrinsics
    fixes = geolocator.fix_pixels(
        pose.lat_deg, pose.lon_deg, pose.alt_m, ins.ppx, ins.ppy,
        orientation=pose.orientation, alt_amsl_m=pose.alt_amsl_m,
    )  # fmt: skip
    if not bool(fixes.ok[0]):
        return None
    ours = (float(fixes.est_lat[0]), float(fixes.est_lon[0]))
    return CentreComparison(
        distance_m(ours, theirs), distance_m((pose.lat_deg, pose.lon_deg), ours)
    )


class CentreCrossCheck:
    """The latest comparison (None: off, no camera centre, or none to compare) and its log."""

    def __init__(self, threshold_m: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.threshold_m = threshold_m
        self.latest: CentreComparison | None = None
        self._clock = clock
        self._compared_at: float | None = None
        self._disagreeing = False

    def check(self) -> Check | None:
        """The ``centre`` health check now; None while there is nothing to compare."""
        found = self.latest
        if found is None or self.threshold_m <= 0:
            return None
        words = f"{found.distance_m:.0f} m from the camera's own, at {found.range_m:.0f} m range"
        if found.disagrees(self.threshold_m):
            return Check.degraded(
                "centre",
                f"sard's image centre is {words} (allowed {found.allowed_m(self.threshold_m):.0f}"
                " m): check camera.mount, the gimbal frame and the heading",
            )
        return Check.ok("centre", f"sard's image centre is {words}")

    async def run(self, hub: TelemetryHub, geolocator: Callable[[], Geolocator]) -> None:
        """Compare each new camera centre; returns at once with the check off. ``geolocator``
        is read each time (self-calibration may replace it)."""
        if self.threshold_m <= 0:
            return
        while True:
            await self._step(hub, geolocator())
            await asyncio.sleep(PERIOD_S)

    async def _step(self, hub: TelemetryHub, geolocator: Geolocator) -> None:
        got = hub.camera.geometry.centre
        if got is None or self._clock() - got[0] > STALE_S:
            self.latest = None
            return
        if got[0] == self._compared_at:
            return
        self._compared_at = got[0]
        if geolocator.dem is not None:  # a DEM's windows are read from disk: off the loop
            found = await asyncio.to_thread(sard_centre, hub, geolocator, got)
        else:
            found = sard_centre(hub, geolocator, got)
        self.latest = found
        disagrees = found is not None and found.disagrees(self.threshold_m)
        if found is not None and disagrees and not self._disagreeing:
            log.warning("camera_centre_disagrees", distance_m=round(found.distance_m, 1),
                        range_m=round(found.range_m, 1), threshold_m=self.threshold_m,
                        hint="check camera.mount, the gimbal frame and the heading")  # fmt: skip
        elif not disagrees and self._disagreeing:
            log.info("camera_centre_agrees")
        self._disagreeing = disagrees
