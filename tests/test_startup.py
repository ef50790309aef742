"""Start-up (issue 22 §2): a run imports and reads only what it needs before its first frame,
and warms the model up at the shapes its frames will have."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from model_support import bundled_model
from scipy.optimize import linear_sum_assignment

from sard.detect.detector import Detector, Settings
from sard.track.tracker import _assign

HEAVY = ("onnx", "scipy.optimize", "matplotlib")
"""Modules the path from exec to READY does without (~0.9, 0.4 and 0.9 s to import)."""


def _loaded_after(code: str) -> list[str]:
    """The `HEAVY` modules a fresh interpreter holds after ``code``."""
    probe = f"import sys\n{code}\nprint([m for m in {HEAVY!r} if m in sys.modules])"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          check=True, timeout=120)  # fmt: skip
    return list(eval(done.stdout.strip().splitlines()[-1]))


def test_the_daemon_loads_the_project_model_without_onnx_scipy_or_matplotlib() -> None:
    code = (
        "import sard.service.daemon, sard.service.wiring\n"
        "from sard.detect.detector import Detector\n"
        f"Detector.load({str(bundled_model('rgb'))!r}, frame_size=(1920, 1080))"
    )
    assert _loaded_after(code) == []


def test_a_manifest_from_the_file_metadata_is_read_by_onnx_runtime_alone(tmp_path: Path) -> None:
    """No sidecar: the manifest comes from the ONNX metadata, which ONNX Runtime's own read
    of the file gives; the `onnx` package is not needed for it."""
    bare = tmp_path / "bare.onnx"
    shutil.copyfile(bundled_model("rgb"), bare)
    det = Detector.load(bare, warm_up=False)
    assert det.manifest_source.endswith("metadata")
    assert det.manifest.head == "ultralytics"
    code = f"from sard.detect.detector import Detector\nDetector.load({str(bare)!r})"
    assert _loaded_after(code) == []


def test_a_replay_report_still_draws_with_matplotlib_imported_when_needed() -> None:
    assert _loaded_after("import sard.replay.report, sard.cli.replay") == []
    assert _loaded_after("from sard.replay.report import _pyplot\n_pyplot()") == ["matplotlib"]


@pytest.mark.parametrize("tiling", ["off", "2x3", "3x4"])
def test_the_warm_up_runs_at_the_input_shapes_of_the_frames_passes(tiling: str) -> None:
    det = Detector.load(bundled_model("rgb"), settings=Settings(tiling=tiling), warm_up=False)
    ran: list[tuple[int, int]] = []
    run = det.run

    def recording(blob: np.ndarray) -> np.ndarray:
        ran.append((blob.shape[3], blob.shape[2]))  # NCHW → (width, height)
        return run(blob)

    object.__setattr__(det, "run", recording)
    det.detect(np.zeros((1080, 1920, 3), np.uint8))
    shapes = det.warm_shapes((1920, 1080))
    assert set(shapes) == set(ran)
    assert shapes[0] == (960, 544)  # the full frame's rectangle, not the 960x960 square
    assert det.warm_shapes(None) == [(960, 960)]


def test_a_model_warmed_at_the_frame_shape_detects_frames_of_that_shape() -> None:
    det = Detector.load(bundled_model("rgb"), frame_size=(1280, 720))
    result = det.detect(np.zeros((720, 1280, 3), np.uint8))
    assert result.detections == [] or all(d.score >= det.settings.conf for d in result.detections)


costs = st.tuples(st.integers(1, 6), st.integers(1, 6)).flatmap(
    lambda shape: arrays(np.float64, shape, elements=st.floats(0.0, 1e6, allow_nan=False))
)


@settings(max_examples=300, deadline=None)
@given(costs)
def test_the_assignment_costs_what_scipys_costs(cost: np.ndarray) -> None:
    rows, cols = _assign(cost)
    ref_rows, ref_cols = linear_sum_assignment(cost)
    assert len(rows) == len(ref_rows) == min(cost.shape)
    assert len(set(rows.tolist())) == len(rows) and len(set(cols.tolist())) == len(cols)
    assert cost[rows, cols].sum() == pytest.approx(cost[ref_rows, ref_cols].sum())
