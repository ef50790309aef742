"""Image masks (`detect.masks`): a detection whose feet fall in a mask never reaches tracking."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sard.config import parse_config
from sard.detect.masks import inside, masked
from sard.detect.postprocess import Detection
from sard.errors import ConfigError
from sard.service.pipeline import FrameProcessor

GEAR = [(0.0, 0.8), (1.0, 0.8), (1.0, 1.0), (0.0, 1.0)]
"""Landing gear along the bottom fifth of the frame."""
NOTCH = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.5, 0.5), (0.0, 1.0)]
"""A concave polygon: the triangle below (0.5, 0.5) is outside."""


def test_inside_a_concave_polygon() -> None:
    assert inside(0.5, 0.2, NOTCH)
    assert not inside(0.5, 0.8, NOTCH)
    assert inside(0.9, 0.8, NOTCH)
    assert not inside(1.5, 0.5, NOTCH)


@given(x=st.floats(0.001, 0.999), y=st.floats(0.001, 0.999))
def test_a_rectangle_is_its_bounds(x: float, y: float) -> None:
    if abs(y - 0.8) > 1e-9:
        assert inside(x, y, GEAR) is (y > 0.8)


def test_the_feet_decide_at_any_resolution() -> None:
    feet_in_gear = (900.0, 700.0, 1000.0, 1000.0)  # bottom centre (950, 1000) of 1080
    feet_above = (900.0, 600.0, 1000.0, 850.0)  # feet at y 850 < 0.8 × 1080 = 864
    assert masked(feet_in_gear, 1920, 1080, [GEAR])
    assert masked((450.0, 350.0, 500.0, 500.0), 960, 540, [GEAR])  # the same, half size
    assert not masked(feet_above, 1920, 1080, [GEAR])
    assert not masked(feet_in_gear, 1920, 1080, [])


def test_masked_detections_are_dropped_before_tracking_and_counted() -> None:
    cfg = parse_config({"detect": {"masks": [GEAR]}})
    proc = FrameProcessor(cfg)
    gear = Detection((900.0, 800.0, 1000.0, 1000.0), 0.9, 0)
    person = Detection((100.0, 100.0, 140.0, 200.0), 0.8, 0)
    out = proc.process(0.0, width=1920, height=1080, detections=[gear, person], pose=None)
    assert out.detections == [person] and out.masked == 1
    assert out.update.track_ids == [1] and len(proc.tracker.tracks) == 1


@pytest.mark.parametrize(("masks", "why"), [
    ([[(0.0, 0.0), (1.0, 1.0)]], "3 to 64 points"),
    ([[(0.0, 0.0), (1.0, 0.0), (1.0, 1.5)]], "normalised"),
])  # fmt: skip
def test_bad_masks_are_refused_with_the_reason(masks: object, why: str) -> None:
    with pytest.raises(ConfigError, match=why):
        parse_config({"detect": {"masks": masks}})
