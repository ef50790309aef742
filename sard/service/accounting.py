"""What the daemon counts and says of each processed frame: fixes, tracks, people without a fix.

Out of `Service._track` so that the loop reads as what happens to a frame, and this as what
metrics and the log are told about it.
"""

from __future__ import annotations

from dataclasses import replace

import structlog
from structlog.contextvars import bound_contextvars

from sard.health import Metrics
from sard.service.health import SCATTER_HINT
from sard.service.pipeline import DroneAt, FrameOutcome, FrameProcessor
from sard.service.reports import PersonReport, where_fields
from sard.track import HELD_HINT

log = structlog.get_logger("sard.service")

MAX_UNLOCATED_TRACKS = 4096
"""Tracks remembered as said unlocated; past it the set starts again (a very long flight)."""


class FrameAccounting:
    """Metrics and log lines for frame outcomes and for confirmed people without a fix."""

    def __init__(self, metrics: Metrics) -> None:
        self.metrics = metrics
        self._unlocated: set[int] = set()

    def count(self, outcome: FrameOutcome, processor: FrameProcessor) -> int:
        """Fixes by status and terrain, masked detections, newly confirmed, held and
        disagreeing tracks (logged once each); returns the people newly confirmed."""
        m = self.metrics
        m.frames_processed.inc()
        if outcome.fixes is not None:
            for status in outcome.fixes.status_text():
                m.fixes.labels(status=status.split(":")[0]).inc()
            terrain = outcome.fixes.terrain
            if terrain is not None:
                for source in terrain[outcome.fixes.ok].tolist():
                    m.fix_terrain.labels(terrain=source).inc()
        elif outcome.detections:
            m.fixes.labels(status="no_pose").inc(len(outcome.detections))
        m.detections_masked.inc(outcome.masked)
        for track in outcome.update.newly_confirmed:
            m.tracks_confirmed.inc()
            with bound_contextvars(track=track.track_id):
                log.info("person_confirmed", score=track.median_score, **where_fields(track))
        for track in outcome.update.newly_held:
            m.tracks_held.inc()
            with bound_contextvars(track=track.track_id):
                log.info("track_held", score=round(track.median_score, 3),
                         floor=processor.tracker.min_median_score, hits=track.hits,
                         hint=HELD_HINT, **where_fields(track))  # fmt: skip
        for track in outcome.newly_disagreeing:
            m.tracks_disagreeing.inc()
            scatter = processor.disagreeing[track.track_id]
            with bound_contextvars(track=track.track_id):
                log.warning("track_fixes_disagree", chi2_per_dof=round(scatter.ratio, 2),
                            fixes=len(track.fixes), hint=SCATTER_HINT)  # fmt: skip
        return len(outcome.update.newly_confirmed)

    def unlocated(self, person: PersonReport) -> PersonReport:
        """A confirmed person without a fix: reported all the same, with the reason and the
        drone's position; said once per track (``person_unlocated``) and counted."""
        track = person.track.track_id
        why = person.outcome.why_no_fix(track)
        drone = person.drone or DroneAt.of_pose(person.pose)
        if track not in self._unlocated:
            if len(self._unlocated) >= MAX_UNLOCATED_TRACKS:
                self._unlocated.clear()
            self._unlocated.add(track)
            self.metrics.persons_unlocated.inc()
            log.warning(
                "person_unlocated",
                track=track,
                reason=why,
                score=person.confidence,
                drone_lat=None if drone is None else round(drone.lat_deg, 7),
                drone_lon=None if drone is None else round(drone.lon_deg, 7),
                hint="reported without a fix: check camera.mount and the gimbal",
            )
        return replace(person, no_fix_reason=why, drone=drone)
