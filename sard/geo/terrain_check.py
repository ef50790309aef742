"""ArduPilot's TERRAIN_REPORT as a cross-check of the DEM and of the altitude.

ArduPilot with a terrain database (``TERRAIN_ENABLE``) reports the ground's AMSL height under
the vehicle (``terrain_height``) and its height above it (``current_height``). sard's fixes
stand on ``[geo] dem`` and the autopilot's AMSL altitude: when the autopilot's ground and the
DEM's differ by tens of metres, one of them (a wrong tile, an ellipsoidal DEM, a baro drift) is
off and every fix with it. Neither is known to be right, so a disagreement is only reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class TerrainReport:
    """One TERRAIN_REPORT: where (deg) and the autopilot's ground and height above it (m)."""

    lat_deg: float
    lon_deg: float
    terrain_height_m: float
    current_height_m: float

    @classmethod
    def from_fields(cls, fields: dict[str, Any]) -> TerrainReport | None:
        """The report in MAVLink's fields (lat/lon in degE7); None for one that is incomplete,
        out of range or not finite."""
        values: list[float] = []
        for name in ("lat", "lon", "terrain_height", "current_height"):
            v = fields.get(name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                return None
            values.append(float(v))
        lat, lon = values[0] / 1e7, values[1] / 1e7
        if not (-90 <= lat <= 90 and -180 <= lon <= 180) or (lat, lon) == (0.0, 0.0):
            return None  # ArduPilot sends 0/0 before its position is known
        return cls(lat, lon, values[2], values[3])


@dataclass(frozen=True, slots=True)
class TerrainComparison:
    """The report against the DEM at its position and the vehicle's AMSL altitude (m)."""

    report: TerrainReport
    dem_m: float
    alt_amsl_m: float

    @property
    def ground_diff_m(self) -> float:
        """The autopilot's ground minus the DEM's."""
        return self.report.terrain_height_m - self.dem_m

    @property
    def height_diff_m(self) -> float:
        """The autopilot's height above terrain minus the altitude above the DEM."""
        return self.report.current_height_m - (self.alt_amsl_m - self.dem_m)

    def disagrees(self, threshold_m: float) -> bool:
        """Either difference beyond ``threshold_m`` (0: never)."""
        worst = max(abs(self.ground_diff_m), abs(self.height_diff_m))
        return threshold_m > 0 and worst > threshold_m

    def describe(self) -> str:
        r = self.report
        return (
            f"TERRAIN_REPORT ground {r.terrain_height_m:.1f} m vs DEM {self.dem_m:.1f} m "
            f"({self.ground_diff_m:+.1f} m); height above terrain {r.current_height_m:.1f} m vs "
            f"{self.alt_amsl_m - self.dem_m:.1f} m above the DEM ({self.height_diff_m:+.1f} m)"
        )


def compare(report: TerrainReport, dem_m: float, alt_amsl_m: float) -> TerrainComparison | None:
    """None where the DEM has no height there (NaN: outside it, a void) or no altitude."""
    if not (math.isfinite(dem_m) and math.isfinite(alt_amsl_m)):
        return None
    return TerrainComparison(report, dem_m, alt_amsl_m)
