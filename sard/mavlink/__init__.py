"""Messages out to the autopilot and GCS: STATUSTEXT reports and target marking."""

from sard.mavlink.marking import MarkOutcome
from sard.mavlink.out import MavlinkOut, OutStats, ReportOutcome

__all__ = ["MarkOutcome", "MavlinkOut", "OutStats", "ReportOutcome"]
