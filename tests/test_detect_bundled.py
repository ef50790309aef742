"""The project's thermal model is the default for a thermal camera when nothing names a model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sard.config import parse_config
from sard.detect.detector import Detector
from sard.detect.store import BUNDLED_MODELS, resolve_model
from sard.errors import ModelError

THERMAL = BUNDLED_MODELS["thermal"]


@pytest.fixture
def no_model_configured(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SARD_MODEL", raising=False)
    monkeypatch.setenv("STATE_DIRECTORY", str(tmp_path / "state"))  # an empty model store


@pytest.mark.usefixtures("no_model_configured")
def test_thermal_falls_back_to_the_project_model_rgb_does_not() -> None:
    if not THERMAL.is_file():
        pytest.skip(f"the project's thermal model is not in this checkout ({THERMAL})")
    assert resolve_model(None, "thermal") == THERMAL
    with pytest.raises(ModelError, match="no detector model"):
        resolve_model(None, "rgb")


@pytest.mark.usefixtures("no_model_configured")
def test_the_thermal_model_loads_and_runs_from_its_manifest() -> None:
    if not THERMAL.is_file():
        pytest.skip(f"the project's thermal model is not in this checkout ({THERMAL})")
    cfg = parse_config({"camera": {"kind": "thermal"}, "detect": {"tiling": "off"}})
    det = Detector.from_config(cfg.detect, kind=cfg.camera.kind)
    assert det.path == THERMAL
    assert det.manifest.head == "ultralytics"
    frame = np.full((512, 640, 3), 40, np.uint8)  # a cold, empty thermal frame
    assert len(det.detect(frame)) == 0
