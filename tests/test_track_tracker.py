"""Tracking: association by image overlap or ground distance, N-of-M confirmation, dropping."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sard.config.track import TrackConfig
from sard.track import GroundPoint, Observation, Tracker, ground_distance_m, iou

LAT0, LON0 = 50.2942, 18.6733
M_PER_DEG = 111_195.0


def point(north_m: float, east_m: float, sigma: float = 1.0) -> GroundPoint:
    lat = LAT0 + north_m / M_PER_DEG
    lon = LON0 + east_m / (M_PER_DEG * np.cos(np.radians(LAT0)))
    return GroundPoint(lat, lon, np.eye(2) * sigma**2, sigma)


def mean_fuse(fixes: Sequence[GroundPoint]) -> GroundPoint:
    lat = float(np.mean([p.lat_deg for p in fixes]))
    lon = float(np.mean([p.lon_deg for p in fixes]))
    return GroundPoint(lat, lon, np.eye(2), 1.0)


def test_iou_basics() -> None:
    assert iou((0, 0, 10, 10), (0, 0, 10, 10)) == 1.0
    assert iou((0, 0, 10, 10), (20, 20, 30, 30)) == 0.0
    assert abs(iou((0, 0, 10, 10), (5, 0, 15, 10)) - 1 / 3) < 1e-12
    assert iou((0, 0, 0, 0), (0, 0, 0, 0)) == 0.0


def test_ground_distance_matches_offsets() -> None:
    assert abs(ground_distance_m(point(0, 0), point(30, 40)) - 50.0) < 0.05


def test_confirms_after_three_of_five_and_only_once() -> None:
    tracker = Tracker(TrackConfig())
    box = (100.0, 100.0, 120.0, 150.0)
    hits = [True, False, True, False, True, True]
    confirmed_at = []
    for frame, seen in enumerate(hits):
        obs = [Observation(box, 0.6, point(0, 0))] if seen else []
        result = tracker.update(frame * 0.1, obs)
        confirmed_at += [frame for _ in result.newly_confirmed]
    assert confirmed_at == [4]
    assert len(tracker.tracks) == 1
    assert tracker.confirmed[0].hits == 4


def test_one_frame_flukes_never_confirm() -> None:
    tracker = Tracker(TrackConfig())
    for frame in range(30):
        # a fluke somewhere new every frame: far apart in the image and on the ground
        x = 50.0 * frame
        obs = [Observation((x, 0.0, x + 10, 10.0), 0.9, point(100.0 * frame, 0))]
        result = tracker.update(frame * 0.1, obs)
        assert result.newly_confirmed == []
        assert result.track_ids == [frame + 1]


def test_low_median_score_does_not_confirm() -> None:
    tracker = Tracker(TrackConfig(min_median_score=0.5))
    box = (0.0, 0.0, 20.0, 40.0)
    for frame, score in enumerate([0.9, 0.3, 0.3, 0.3, 0.3]):
        tracker.update(frame * 0.1, [Observation(box, score)])
    assert tracker.confirmed == []


def test_moving_camera_associates_by_ground_distance() -> None:
    """The box jumps across the image (camera turned) but the fix stays: one track."""
    tracker = Tracker(TrackConfig(), fuse=mean_fuse)
    boxes = [(0.0, 0.0, 20.0, 40.0), (500.0, 300.0, 520.0, 340.0), (900.0, 10.0, 920.0, 50.0)]
    for frame, box in enumerate(boxes):
        tracker.update(frame * 0.1, [Observation(box, 0.7, point(0.5 * frame, 0))])
    assert len(tracker.tracks) == 1
    track = tracker.confirmed[0]
    assert track.fused is not None
    assert ground_distance_m(track.fused, point(0.5, 0)) < 0.01


def test_two_people_stay_two_tracks_and_old_tracks_drop() -> None:
    tracker = Tracker(TrackConfig(drop_after_s=1.0))
    a, b = (0.0, 0.0, 20.0, 40.0), (300.0, 0.0, 320.0, 40.0)
    for frame in range(5):
        obs = [Observation(a, 0.8, point(0, 0)), Observation(b, 0.8, point(0, 30))]
        tracker.update(frame * 0.1, obs)
    assert sorted(t.track_id for t in tracker.confirmed) == [1, 2]
    result = tracker.update(2.0, [])
    assert sorted(result.dropped) == [1, 2]
    assert tracker.tracks == []


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=5, max_size=20),
    st.floats(0.3, 1.0),
)
def test_a_jittering_person_is_one_confirmed_track(
    jitter: list[tuple[float, float]], score: float
) -> None:
    """Pixel jitter of a few px and ground jitter under the gate never split a person."""
    tracker = Tracker(TrackConfig())
    for frame, (dx, dy) in enumerate(jitter):
        box = (200.0 + dx, 100.0 + dy, 230.0 + dx, 160.0 + dy)
        tracker.update(frame * 0.2, [Observation(box, score, point(dx, dy))])
    assert len(tracker.tracks) == 1
    assert len(tracker.confirmed) == 1


def test_a_track_with_the_hits_but_not_the_score_is_held_once_then_may_confirm() -> None:
    """A person scored low (half-hidden, or a model whose threshold is below the floor) was
    dropped without a trace: now it is said once as held, and confirms if its score rises."""
    tracker = Tracker(TrackConfig(min_median_score=0.5))
    box = (0.0, 0.0, 20.0, 40.0)
    held_at, confirmed_at = [], []
    for frame, score in enumerate([0.3, 0.3, 0.3, 0.3, 0.8, 0.8, 0.8, 0.8]):
        result = tracker.update(frame * 0.1, [Observation(box, score)])
        held_at += [frame for _ in result.newly_held]
        confirmed_at += [frame for _ in result.newly_confirmed]
    assert held_at == [2]  # the third hit: three of five, median 0.3 < 0.5
    assert confirmed_at == [6]  # the median of the last five reaches 0.8 at the seventh
    (track,) = tracker.tracks
    assert track.held and track.confirmed


def test_a_track_that_confirms_outright_is_never_held() -> None:
    tracker = Tracker(TrackConfig())
    box = (0.0, 0.0, 20.0, 40.0)
    for frame in range(6):
        result = tracker.update(frame * 0.1, [Observation(box, 0.9)])
        assert result.newly_held == []
    assert not tracker.tracks[0].held and tracker.tracks[0].confirmed
