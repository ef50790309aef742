"""Associate detections across frames and confirm a person after N hits in M frames.

The camera moves, so image overlap alone is not enough to tell that two boxes are the same
person: association accepts a pair when the boxes overlap (IoU ≥ ``iou_min``) *or* their ground
fixes lie within ``gate_m`` of each other, and the assignment is solved globally (Hungarian) on a
cost that prefers whichever evidence is stronger. A track is confirmed once it was hit in at
least ``confirm_hits`` of the last ``confirm_window`` processed frames and the median detection
score reaches ``min_median_score`` (Frigate's habit against one-frame false alarms). Only
confirmed tracks are reported. A track with the hits but not the score is *held*, said once
(`FrameResult.newly_held`): a person half-hidden in scrub, or a model whose own threshold is
below the floor, would otherwise vanish without a trace. Pure logic: no I/O, no clock — times
come in with each frame.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sard.config.track import TrackConfig
from sard.earth import distance_m

_INFEASIBLE = 1e6

HELD_HINT = (
    "seen often enough to confirm, scored below track.min_median_score: not "
    "reported; look at the frames, or lower the floor if the model scores people low"
)

Box = tuple[float, float, float, float]
"""x1, y1, x2, y2 in source pixels."""


@dataclass(frozen=True, slots=True)
class GroundPoint:
    """One geolocated point: WGS84 degrees and its horizontal covariance (north, east; m²)."""

    lat_deg: float
    lon_deg: float
    cov_ne: NDArray[np.float64]
    sigma_m: float
    terrain: str | None = None
    """Terrain source of the fix (``dem``, ``flat-home``, ``flat-configured``; a fused point
    of several: ``mixed``); None when not known."""


@dataclass(frozen=True, slots=True)
class Observation:
    """One detection in one frame, with its ground fix when the pose allowed one."""

    box: Box
    score: float
    fix: GroundPoint | None = None


FuseFn = Callable[[Sequence[GroundPoint]], GroundPoint | None]
"""Turns a track's fixes into one fused fix (the geo engine's fusion is injected here)."""


@dataclass(slots=True)
class Track:
    """A person hypothesis: its recent boxes and fixes, hit history and fused position."""

    track_id: int
    box: Box
    first_seen: float
    last_seen: float
    scores: deque[float]
    history: deque[bool]
    fixes: list[GroundPoint] = field(default_factory=list)
    fused: GroundPoint | None = None
    confirmed: bool = False
    held: bool = False
    """It had the hits to confirm while its median score was below the floor."""
    hits: int = 0

    @property
    def median_score(self) -> float:
        return float(np.median(self.scores)) if self.scores else 0.0

    @property
    def position(self) -> GroundPoint | None:
        """Where the person is believed to be: the fused fix, else the latest fix."""
        return self.fused or (self.fixes[-1] if self.fixes else None)


@dataclass(frozen=True, slots=True)
class FrameResult:
    """What one frame changed: tracks that were hit, tracks confirmed by this frame, dropped ids."""

    track_ids: list[int]
    """Per observation, in input order: the id of the track it joined or started."""
    hit: list[Track]
    newly_confirmed: list[Track]
    dropped: list[int]
    newly_held: list[Track] = field(default_factory=list)
    """Tracks that first had the hits but not the median score in this frame."""


def iou(a: Box, b: Box) -> float:
    """Intersection over union of two boxes (0 for degenerate boxes)."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def ground_distance_m(a: GroundPoint, b: GroundPoint) -> float:
    """Horizontal distance between two fixes (`sard.earth.distance_m`)."""
    return distance_m((a.lat_deg, a.lon_deg), (b.lat_deg, b.lon_deg))


class Tracker:
    """Multi-frame association and N-of-M confirmation for one camera."""

    def __init__(
        self, config: TrackConfig, fuse: FuseFn | None = None, max_fixes_per_track: int = 200
    ) -> None:
        self._cfg = config
        self._fuse = fuse
        self._max_fixes = max_fixes_per_track
        self._tracks: dict[int, Track] = {}
        self._next_id = 1

    @property
    def tracks(self) -> list[Track]:
        return list(self._tracks.values())

    @property
    def min_median_score(self) -> float:
        """The median score a track needs to confirm (`TrackConfig`)."""
        return self._cfg.min_median_score

    @property
    def confirmed(self) -> list[Track]:
        return [t for t in self._tracks.values() if t.confirmed]

    def update(self, t: float, observations: Sequence[Observation]) -> FrameResult:
        """Feed one processed frame (possibly with no detections) captured at time ``t`` (s)."""
        tracks = list(self._tracks.values())
        pairs = self._associate(tracks, observations)
        matched_tracks = {ti for ti, _ in pairs}
        matched_obs = {oi for _, oi in pairs}
        hit: list[Track] = []
        newly: list[Track] = []
        track_ids = [0] * len(observations)
        for ti, oi in pairs:
            track = tracks[ti]
            self._hit(track, observations[oi], t)
            hit.append(track)
            track_ids[oi] = track.track_id
        for ti, track in enumerate(tracks):
            if ti not in matched_tracks:
                track.history.append(False)
        for oi, obs in enumerate(observations):
            if oi not in matched_obs:
                track = self._start(obs, t)
                hit.append(track)
                track_ids[oi] = track.track_id
        held: list[Track] = []
        for track in hit:
            if track.confirmed:
                continue
            if self._confirms(track):
                track.confirmed = True
                newly.append(track)
            elif not track.held and self._has_hits(track):
                track.held = True
                held.append(track)
        dropped = [
            tid for tid, tr in self._tracks.items() if t - tr.last_seen > self._cfg.drop_after_s
        ]
        for tid in dropped:
            del self._tracks[tid]
        return FrameResult(track_ids=track_ids, hit=hit, newly_confirmed=newly, dropped=dropped,
                           newly_held=held)  # fmt: skip

    def _has_hits(self, track: Track) -> bool:
        return sum(track.history) >= self._cfg.confirm_hits

    def _confirms(self, track: Track) -> bool:
        return self._has_hits(track) and track.median_score >= self._cfg.min_median_score

    def _start(self, obs: Observation, t: float) -> Track:
        window = self._cfg.confirm_window
        track = Track(
            track_id=self._next_id,
            box=obs.box,
            first_seen=t,
            last_seen=t,
            scores=deque(maxlen=window),
            history=deque(maxlen=window),
        )
        self._next_id += 1
        self._tracks[track.track_id] = track
        self._hit(track, obs, t)
        return track

    def _hit(self, track: Track, obs: Observation, t: float) -> None:
        track.box = obs.box
        track.last_seen = t
        track.hits += 1
        track.scores.append(obs.score)
        track.history.append(True)
        if obs.fix is not None:
            track.fixes.append(obs.fix)
            if len(track.fixes) > self._max_fixes:
                del track.fixes[0]
            track.fused = self._fuse(track.fixes) if self._fuse else None

    def _associate(
        self, tracks: Sequence[Track], observations: Sequence[Observation]
    ) -> list[tuple[int, int]]:
        if not tracks or not observations:
            return []
        cost = np.full((len(tracks), len(observations)), _INFEASIBLE)
        for ti, track in enumerate(tracks):
            where = track.position
            for oi, obs in enumerate(observations):
                overlap = iou(track.box, obs.box)
                candidates = []
                if overlap >= self._cfg.iou_min:
                    candidates.append(1.0 - overlap)
                if where is not None and obs.fix is not None:
                    dist = ground_distance_m(where, obs.fix)
                    if dist <= self._cfg.gate_m:
                        candidates.append(dist / self._cfg.gate_m)
                if candidates:
                    cost[ti, oi] = min(candidates)
        rows, cols = _assign(cost)
        return [
            (int(r), int(c)) for r, c in zip(rows, cols, strict=True) if cost[r, c] < _INFEASIBLE
        ]


def _assign(cost: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The minimum-cost assignment of rows to columns. One track or one detection — nearly
    every frame of a search — is its row's (column's) cheapest entry; only a real contest of
    several tracks and detections imports scipy's solver (its import costs ~0.4 s, not paid at
    start-up: the daemon's tracking stage loads it on a thread before its first frame)."""
    if cost.shape[0] == 1:
        return np.zeros(1, np.intp), np.array([int(np.argmin(cost[0]))], np.intp)
    if cost.shape[1] == 1:
        return np.array([int(np.argmin(cost[:, 0]))], np.intp), np.zeros(1, np.intp)
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(cost)
    return rows, cols


def preload_solver() -> None:
    """Import the solver `_assign` needs for a contest (blocking: call it on a thread)."""
    import scipy.optimize  # noqa: F401
