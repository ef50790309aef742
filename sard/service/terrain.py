"""The TERRAIN_REPORT cross-check in the running daemon (`sard.geo.terrain_check`).

Once a second at most, the latest TERRAIN_REPORT the hub holds is compared with the DEM at its
position (sampled on a thread: a GeoTIFF window read is file I/O) and the vehicle's AMSL
altitude. A disagreement beyond ``[geo] terrain_check_m`` is logged once per episode
(``terrain_disagrees``) and degrades the ``terrain`` health check (`terrain_health`).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

import structlog

from sard.geo.dem import Dem
from sard.geo.terrain_check import TerrainComparison, TerrainReport, compare
from sard.health import Check
from sard.service.health import terrain_health
from sard.telemetry.hub import TelemetryHub

log = structlog.get_logger("sard.service")

PERIOD_S = 1.0
"""ArduPilot sends TERRAIN_REPORT at a few Hz at most; one comparison a second is plenty."""
REPORT_STALE_S = 10.0
"""A report older than this is no longer compared (the check goes away)."""


class TerrainCrossCheck:
    """The latest comparison (None: no DEM, no report, or no DEM height there) and its log."""

    def __init__(self, threshold_m: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.threshold_m = threshold_m
        self.latest: TerrainComparison | None = None
        self._clock = clock
        self._compared_at: float | None = None  # the hub's arrival time of the report compared
        self._disagreeing = False

    def check(self) -> Check | None:
        """The ``terrain`` health check now (`terrain_health`)."""
        return terrain_health(self.latest, self.threshold_m)

    async def run(self, hub: TelemetryHub, dem: Dem | None) -> None:
        """Compare each new report; returns at once without a DEM or with the check off."""
        if dem is None or self.threshold_m <= 0:
            return
        while True:
            await self._step(hub, dem)
            await asyncio.sleep(PERIOD_S)

    async def _step(self, hub: TelemetryHub, dem: Dem) -> None:
        got, position = hub.terrain, hub.latest_position()
        if got is None or self._clock() - got[0] > REPORT_STALE_S:
            self.latest = None
            return
        at, raw = got
        report = None if raw is None else TerrainReport.from_fields(raw.fields)
        if at == self._compared_at or report is None or position is None:
            return
        self._compared_at = at
        height = await asyncio.to_thread(dem.elevation_m, report.lat_deg, report.lon_deg)
        self.latest = found = compare(report, float(height[0]), position.alt_amsl_m)
        disagrees = found is not None and found.disagrees(self.threshold_m)
        if disagrees and not self._disagreeing and found is not None:
            log.warning(
                "terrain_disagrees",
                threshold_m=self.threshold_m,
                ground_diff_m=round(found.ground_diff_m, 1),
                height_diff_m=round(found.height_diff_m, 1),
                reason=found.describe(),
            )
        self._disagreeing = disagrees
