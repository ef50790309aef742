"""The default demo scenario loads for both the fake and the renderer, and its person is found."""

from __future__ import annotations

from pathlib import Path

from model_support import bundled_model

from sard.config import SardConfig
from sard.detect.detector import Detector
from sard.track import iou
from sitl.scene import SceneRenderer, load_scene

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "sitl" / "scenarios" / "demo.toml"


def test_demo_scene_loads() -> None:
    spec = load_scene(DEMO)
    assert spec.scenario.name == "demo"
    assert spec.scenario.flight.altitude_m == 15.0
    assert [p.pose for p in spec.persons] == ["standing"]
    assert {d.kind for d in spec.distractors} == {"bag", "rock", "shadow"}


def test_the_default_detector_finds_the_demo_person_and_nothing_else() -> None:
    """The RGB default (the project's own model, models/rgb/) on the demo frame at 15 m."""
    spec = load_scene(DEMO)
    frame = SceneRenderer(spec).render(10.0)  # hovering at 15 m
    (person,) = frame.persons
    assert person.in_view and person.box is not None
    cfg = SardConfig().detect.model_copy(update={"model": str(bundled_model("rgb"))})
    found = Detector.from_config(cfg).detect(frame.image, alt_m=15.0, hfov_deg=76.0)
    assert len(found) == 1
    assert found.detections[0].score >= 0.5
    assert iou(found.detections[0].box, person.box) > 0.5
